"""The thesis's MPC and SMPC (chapter 4) as batched QPs: model, chance tightening, the six controllers.

Public surface: `MPCParams` (static), `ControllerSettings` (array data, batchable) with `preset`,
`make_settings`, `stack_settings`; `solve` (one robot), `solve_batch`,
`build_qp`; `chance_tightening`, `truncate_tightening`; `SolvePath`, `Infeasible`, `Tightening`.
"""

from jaxsmpc.mpc.chance import Tightening, chance_tightening, quantile_factor, truncate_tightening
from jaxsmpc.mpc.controller import (
    QP,
    MPCOutput,
    SolvePath,
    Problem,
    WarmStart,
    build,
    build_qp,
    cold_start,
    solve,
    solve_batch,
)
from jaxsmpc.mpc.model import (
    Condensed,
    DiscreteModel,
    angular_momentum_rate,
    condense,
    discretise,
    rollout,
)
from jaxsmpc.mpc.settings import (
    PRESETS,
    ControllerSettings,
    Infeasible,
    MPCParams,
    make_settings,
    preset,
    stack_settings,
    validate_settings,
)

__all__ = [
    "PRESETS",
    "QP",
    "Condensed",
    "ControllerSettings",
    "DiscreteModel",
    "Infeasible",
    "MPCOutput",
    "MPCParams",
    "SolvePath",
    "Problem",
    "Tightening",
    "WarmStart",
    "angular_momentum_rate",
    "build",
    "build_qp",
    "cold_start",
    "chance_tightening",
    "condense",
    "discretise",
    "make_settings",
    "preset",
    "quantile_factor",
    "rollout",
    "solve",
    "solve_batch",
    "stack_settings",
    "truncate_tightening",
    "validate_settings",
]
