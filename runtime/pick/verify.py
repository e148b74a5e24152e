"""Grasp verification from the gripper's own encoders (paper: Grasp Execution and Verification).

Open-loop execution gets one cheap, proprioceptive check per phase:

- position check, after the close command: fingers closer than `empty_width` closed on
  nothing (an empty grasp);
- velocity check, during a lift the transport waits for (as the paper): under force control the
  fingers stall on a held part, so a finger speed above `slip_speed` means they are still
  closing: the part slipped or fell out. The speed is the closing speed averaged over
  `slip_window` seconds (the encoder's width change over that time): a contact solver's
  (or a real encoder's) single-sample jitter, back and forth while the arm accelerates, is
  not the sustained closing of fingers that lost their part; nor is closing back that
  leaves them wider than where they gripped (a part turning in the pads pushes them apart,
  by up to 6 mm for part B held by its 5 mm flange rim, and they follow it back: in the
  simulated bin 12 of 14 such "slips" delivered their part). The position check is repeated
  at the end of each carried motion: fingers closed to `empty_width` hold nothing any more;
- position check only, for the transport, and for a lift blended into it (the carry, which ends over
  the tray before any verdict on its lift could stop it): there a part that turns or shifts in the
  pads under the arm's accelerations makes the fingers close fast and stall again on it, and it
  arrives (a 30-minute simulated run: 15 of 21 such transport "slips" delivered their part to the
  tray; in the blended lift, 3 of 7 in 14 minutes, at 114-138 mm/s). A part that falls out leaves
  the fingers closed: `lost`.

Both read only `Gripper.width()` and `Gripper.trace()`: the same on the real gripper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import ConfigError


@dataclass(frozen=True)
class Verification:
    empty_width: float  # m: the paper's epsilon (0.1 mm)
    slip_speed: float  # m/s
    slip_window: float  # s

    @classmethod
    def from_recipe(cls, cfg: Any) -> Verification:
        c = to_plain(cfg)
        try:
            v = cls(float(c["empty_width"]), float(c["slip_speed"]), float(c["slip_window"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"run recipe section verify needs empty_width (m), slip_speed (m/s), slip_window (s): {e}") from e
        if v.empty_width <= 0 or v.slip_speed <= 0 or v.slip_window <= 0:
            raise ConfigError(f"verify.empty_width and verify.slip_speed must be positive, got {v}")
        return v

    def after_close(self, width: float) -> str | None:
        """'empty' if the fingers closed on nothing, else None."""
        return "empty" if width < self.empty_width else None

    def while_carrying(self, trace: NDArray[np.float64]) -> tuple[str | None, float]:
        """('slip' or None, the largest closing speed) over an encoder trace of (t, width, velocity) rows."""
        T = np.asarray(trace, dtype=np.float64).reshape(-1, 3)
        v, width = closing_speed(T[:, 0], T[:, 1], self.slip_window)
        v = v[width < T[0, 1] - self.empty_width] if len(T) else v  # closing past where the fingers gripped
        vmax = float(v.max()) if len(v) else 0.0
        return ("slip" if vmax > self.slip_speed or self.lost(T) else None), vmax

    def lost(self, trace: NDArray[np.float64]) -> bool:
        """Whether the fingers ended an encoder trace of (t, width, velocity) rows closed: they hold nothing."""
        T = np.asarray(trace, dtype=np.float64).reshape(-1, 3)
        return len(T) > 0 and T[-1, 1] < self.empty_width


def closing_speed(t: NDArray[np.float64], width: NDArray[np.float64], window: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The fingers' closing speed averaged over each `window` s of the trace (the whole trace if shorter), and the
    width at the end of each such window."""
    if len(t) < 2 or t[-1] <= t[0]:
        return np.zeros(0), np.zeros(0)
    if t[-1] - t[0] < window:
        return np.array([(width[0] - width[-1]) / (t[-1] - t[0])]), width[-1:]
    j = np.searchsorted(t, t - window + 1e-9, side="right") - 1  # the last sample at least `window` back
    ok = j >= 0
    return (width[j[ok]] - width[ok]) / (t[ok] - t[j[ok]]), width[ok]
