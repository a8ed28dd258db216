"""Placeholder until the sim bridge node lands."""


def main() -> None:
    raise SystemExit("sim_bridge node not implemented yet")
