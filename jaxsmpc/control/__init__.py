"""The walking controller of the thesis (§3.4, Figure 11) and its closed loop with the simulator.

Parts, one module each: `gait` (trot schedule, eq 27-28), `footholds` (eq 26-28, adapted on the
terrain, §3.4.3), `com_reference` (eq 29-33), `legs` (swing and stance leg control, §3.4.7-3.4.8),
`trunk` (the trunk controller's whole-body QP, eq 54-59); `tick` (one MPC tick of one trial),
`loop` (the jitted loop over ticks: `program`, `initial_carry`, `rollout`), `batch` (`run_batch`
of many trials, on one device or a mesh), `config` (`LoopConfig` and the loop's QP settings).
"""

from jaxsmpc.control.batch import make_trial, run_batch, with_trunk_controller
from jaxsmpc.control.config import FAST_QP, LOOP_CONFIGS, LOOP_QP, MU_WALK, Q_EQ86, Q_WALK, LoopConfig, named_loop
from jaxsmpc.control.logs import Outcome, TickLog
from jaxsmpc.control.loop import Diagnostics, MPCRecord, Program, initial_carry, program, rollout
from jaxsmpc.control.tick import Carry, Trial

__all__ = [
    "FAST_QP",
    "LOOP_CONFIGS",
    "LOOP_QP",
    "MU_WALK",
    "Q_EQ86",
    "Q_WALK",
    "Carry",
    "Diagnostics",
    "LoopConfig",
    "MPCRecord",
    "Outcome",
    "Program",
    "TickLog",
    "Trial",
    "initial_carry",
    "make_trial",
    "program",
    "rollout",
    "run_batch",
    "named_loop",
    "with_trunk_controller",
]
