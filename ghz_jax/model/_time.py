"""Units and the time axis (docs/model.md §1).

The step ``dt``, the time units a timescale may be given in, and the thin-disk age that plots
put on their time axes."""

from __future__ import annotations

import numpy as np

#: Time step of the automaton, Myr (docs/model.md §1; the paper's §2: "the time step is 1 Myr"),
#: and the spacing of every output's time axis. ``Galaxy.dt_myr`` may refine the kernels' step
#: to ``1/k`` Myr (§18); they then read timescales in steps (``TransitionTensor.in_steps``), so
#: within a kernel this constant is one step.
DT_MYR = 1.0
#: Most steps per Myr (``1/Galaxy.dt_myr``), and most steps of a history (``t_now/dt_myr``:
#: the bound on ``t_now`` at 1 Myr, which keeps the clock kernel's float32 event times within
#: 1/16 of a step).
MAX_SUBSTEPS = 100
MAX_STEPS = 1_000_000
#: The float32 range (largest finite, smallest normal) of the model's arrays: timescales in Myr
#: and the reset rates' SFR scaling are held in float32 (docs/model.md §2, §5).
F32_MAX = float(np.finfo(np.float32).max)
F32_TINY = float(np.finfo(np.float32).tiny)
#: Myr per unit, for timescales given with an explicit unit.
UNITS = {"yr": 1e-6, "Myr": 1.0, "Gyr": 1e3}


#: docs/model.md §1: the paper's time axis is the thin-disk age less its first 3.1 Gyr.
T_OFFSET_GYR = 3.1


def disk_age_gyr(t, t_offset_gyr: float = T_OFFSET_GYR) -> np.ndarray:
    """Thin-disk age in Gyr of step ``t``, ``t·dt/1000 + t_offset`` (docs/model.md §1, plot axes)."""
    return np.asarray(t, float) * DT_MYR / 1000.0 + t_offset_gyr
