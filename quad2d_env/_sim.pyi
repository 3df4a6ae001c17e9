"""Type stub of the native kernel ``quad2d_env._sim`` (``_sim.c``).

The kernel reads and writes the arrays it is given in place: each must be C-contiguous and
writable, of the dtype named here, and sized for ``task["n"]`` drones.
"""

from typing import final

import numpy as np
import numpy.typing as npt

BLOCK: int
"""Drones per block of the kernel's loop (a thread's unit of work)."""
PAR_MIN: int
"""Batches of fewer drones run on the calling thread alone."""
CPU_COUNT: int
"""Cores this process may run on (its affinity mask), as the kernel counted them at import."""

@final
class Kernel:
    """Steps N planar quadrotors over arrays owned by quad2d_env.simulator.Simulator."""

    def __init__(
        self,
        task: dict[str, float],
        state: npt.NDArray[np.float64],
        coef: npt.NDArray[np.float64],
        ring: npt.NDArray[np.float64],
        target: npt.NDArray[np.float64],
        obs: npt.NDArray[np.float32],
        reward: npt.NDArray[np.float64],
        flags: npt.NDArray[np.uint8],
        steps: npt.NDArray[np.int32],
        arrival: npt.NDArray[np.int32],
        inside: npt.NDArray[np.int32],
        terminated: npt.NDArray[np.bool_],
        truncated: npt.NDArray[np.bool_],
        arrived: npt.NDArray[np.bool_],
        failed: npt.NDArray[np.bool_],
        held: npt.NDArray[np.bool_],
        t: npt.NDArray[np.float64],
        arrival_time: npt.NDArray[np.float64],
        hold: npt.NDArray[np.float64],
        done: npt.NDArray[np.bool_] | None = None,
    ) -> None: ...
    # The step methods take any object: an action that is not a C-contiguous float32/float64 array
    # of the right size raises TypeError (the caller converts and retries), a non-finite one
    # ValueError (nothing stepped).
    def step(self, action: object, /) -> tuple[float, int]:
        """Advance every drone by one control period; drone 0's (reward, flags)."""
    def advance(self, action: object, /) -> int:
        """step() for the batch environments (strict shape (n, 2)); the number of finished drones."""
    def step_env(self, action: object, /) -> tuple[float, bool, bool, bool, bool, bool, float, float | None, float]:
        """step() for the single environment (strict shape); drone 0's (reward, terminated, truncated,
        arrived, failed, held, t, arrival_time or None, hold)."""
    def observe(self) -> None:
        """Recompute obs from state (after a reset)."""
    def restart(self, index: npt.NDArray[np.int64], /) -> None:
        """Clear the clocks, flags and outcome of drones ``index`` and recompute their obs."""
    def place(
        self,
        index: npt.NDArray[np.int64],
        states: npt.NDArray[np.float64],
        targets: npt.NDArray[np.float64],
        throttle: float,
        /,
    ) -> None:
        """Drones ``index`` at absolute ``states`` ``(k, 6)`` with ``targets`` ``(k, 2)``, motors and
        delay line at ``throttle``, then restart(index)."""
    @property
    def head(self) -> int:
        """Read position of the delay ring buffer."""
    @property
    def ndone(self) -> int:
        """Drones terminated or truncated by the last step."""
    @property
    def max_threads(self) -> int:
        """Threads for a step of at least PAR_MIN drones, the caller included (0: every core)."""
    @max_threads.setter
    def max_threads(self, value: int, /) -> None: ...
