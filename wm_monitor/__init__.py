"""wm_monitor."""
