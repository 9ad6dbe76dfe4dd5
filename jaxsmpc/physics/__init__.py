"""HyQ in MuJoCo-MJX: loading a course, batched reset and stepping, observation (`sim`); the
joint-PD stand demo (`stand`); rendering a trajectory to frames (`render`)."""
