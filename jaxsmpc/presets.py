"""The six controllers compared in the thesis (§5.2), by name: which of the MPC's variants each turns on.

(omega_bounds, chance, L̇ weighting): the angular-velocity bounds of eq 65-69, their chance-constraint
tightening of eq 80-81 (needs the bounds), and the angular-momentum-rate weight R_L of eq 75, 86.
A light module on purpose (no JAX), so that commands, reports and the settings schema can name
the presets, and the other per-trial choices below, without loading the closed loop.
"""

PRESETS: dict[str, tuple[bool, bool, bool]] = {
    "MPC": (False, False, False),
    "MPC-C": (True, False, False),
    "SMPC": (True, True, False),
    "MPC-L": (False, False, True),
    "MPC-CL": (True, False, True),
    "SMPC-L": (True, True, True),
}

# the stance legs' torques: the Jacobian transpose of the MPC's forces, or the trunk controller's
# whole-body QP (eq 59); `jaxsmpc.control.trunk`
STANCE_MAPPINGS = ("jt", "wbc")

# the plant's uncertainty settings, per trial (`jaxsmpc.control.uncertainty.Plant`)
PLANT_SETTINGS = ("noise_tau", "latency", "push_force", "push_duration", "push_rate")
