"""The HyQ quadruped for MuJoCo/MJX: hyq.xml (model), constants.py (names and numbers)."""
