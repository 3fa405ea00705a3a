"""The launcher's progress bar on stderr while a run goes (``lyapgrid.progress``: tqdm, drawn when
stderr is a terminal or ``LYAPGRID_PROGRESS=always``): steps done, simulated time, wall s per
simulated s."""
from __future__ import annotations

import time


class RunProgress:
    def __init__(self, n_steps: int, exchange_dt: float, enabled: bool = True, desc: str = "simulating"):
        from lyapgrid import progress
        self.dt = float(exchange_dt)
        self.t0 = time.monotonic()
        self.bar = progress.bar(int(n_steps), desc, unit="step", on=None if enabled else False)

    def update(self, last_step: int, sim_t: float | None = None):
        if self.bar is None or last_step < 0:
            return
        done = min(last_step + 1, self.bar.total)
        if done > self.bar.n:
            t = (last_step + 1) * self.dt                   # simulated time reached after step last_step
            wall = time.monotonic() - self.t0
            self.bar.set_postfix_str(f"t={t:.2f} s, {wall / max(t, 1e-9):.2f} s/s", refresh=False)
            self.bar.update(done - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None
