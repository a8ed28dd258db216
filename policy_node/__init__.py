"""policy_node."""
