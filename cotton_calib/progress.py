"""One progress display for a whole campaign of simulations.

:func:`cotton_calib.sim.runner.run_specs` reports every simulation it keeps or finishes to a
:class:`CampaignProgress`. ``calibrate`` keeps one alive across all its stages, so the user sees a single
bar whose total is every simulation planned so far (the design, then each verification round as it is
added), with the elapsed time, an ETA, the current stage and one line per finished simulation.

The counts are kept even when the display is disabled, so callers (and tests) can read what was planned,
kept and run.

Example
-------
>>> bar = CampaignProgress(enabled=False)
>>> bar.plan("design", 4)
>>> bar.stage("simulate the design", key="design")
>>> bar.begin(4, kept=1)
>>> bar.total, bar.completed, bar.kept
(4, 1, 1)
"""

from __future__ import annotations

import math
import time


class CampaignProgress:
    """Campaign-level progress: planned total per stage, kept/finished counts, elapsed and ETA (rich).

    ``plan(key, n)`` sets (or replaces) the number of simulations a stage will need; the total is the sum
    over stages, so it grows when a round is added and shrinks when a plan is refined. ``begin`` is called
    by ``run_specs`` with the simulations it really has, which replaces the plan of the current stage.
    The ETA uses only simulations run in this session (wall time per simulation, parallelism included),
    never the ones kept from earlier runs, which cost nothing.
    """

    def __init__(self, enabled: bool = True, console=None, label: str = "simulations", clock=time.perf_counter):
        self.enabled = bool(enabled)
        self.clock = clock  # seconds, monotonic; replaceable so the ETA can be checked
        self.console = console
        self.label = label
        self.kept = 0  # valid earlier runs reused
        self.executed = 0  # simulations finished in this session (ok or failed)
        self.failed = 0
        self.stage_name = ""
        self._plans: dict[str, int] = {}
        self._stage_key: str | None = None
        self._anonymous = 0
        self._t_run0: float | None = None
        self._t_last: float | None = None
        self._depth = 0
        self._p = None
        self._task = None
        self._last = ""

    # ------------------------------------------------------------------------------------------ counts
    @property
    def total(self) -> int:
        """Simulations planned so far, all stages."""
        return sum(self._plans.values())

    @property
    def completed(self) -> int:
        """Simulations kept from earlier runs or finished now."""
        return self.kept + self.executed

    def plan(self, key: str, n: int) -> None:
        """Stage ``key`` will need ``n`` simulations (replaces an earlier plan for ``key``)."""
        if int(n) < 0:
            raise ValueError(f"planned simulations = {n}; allowed: integer >= 0")
        self._plans[str(key)] = int(n)
        self._refresh()

    def stage(self, name: str, key: str | None = None) -> None:
        """Show ``name`` as the current stage; simulations begun now count against plan ``key``."""
        self.stage_name = name
        self._stage_key = key
        self._refresh()

    def begin(self, n: int, kept: int = 0, workers: str = "") -> None:
        """A batch of ``n`` simulations starts, ``kept`` of them valid from earlier runs (run_specs)."""
        key = self._stage_key
        if key is None:  # no stage plan: every batch adds to the total
            self._anonymous += 1
            key = f"batch {self._anonymous}"
        self._plans[key] = int(n)
        self.kept += int(kept)
        if n > kept and self._t_run0 is None:
            self._t_run0 = self.clock()
        self._last = f"{kept} kept from earlier runs" + (f", {workers}" if workers else "")
        self._refresh()

    def done(self, row: dict) -> None:
        """One simulation finished: count it and print its line (id, status, angle, wall time, reason)."""
        self.executed += 1
        self._t_last = self.clock()
        if row.get("status") != "ok":
            self.failed += 1
        self._last = f"last: {row.get('sim_id')} {row.get('status')}"
        if self._p is not None:
            self._p.console.print(self.line(row))
        self._refresh()

    @staticmethod
    def line(row: dict) -> str:
        """The one-line account of a finished simulation."""
        angle = row.get("angle_deg")
        a = f" angle {angle:.1f}°" if isinstance(angle, float) and math.isfinite(angle) else ""
        wall = row.get("solver_wall_s")
        w = f" {wall:.0f} s" if isinstance(wall, (int, float)) and math.isfinite(wall) else ""
        msg = f"{row.get('sim_id')}: {row.get('status')}{a}{w}"
        if row.get("status") != "ok":
            msg += f" — {row.get('reason')}"
        return msg

    def eta_s(self, now: float | None = None) -> float | None:
        """Seconds left at this session's pace; None before the first simulation of the session finished."""
        remaining = self.total - self.completed
        if remaining <= 0:
            return 0.0
        if not self.executed or self._t_run0 is None or self._t_last is None:
            return None
        per_sim = (self._t_last - self._t_run0) / self.executed
        now = self.clock() if now is None else now
        return max(0.0, remaining * per_sim - (now - self._t_last))

    # ----------------------------------------------------------------------------------------- display
    def __enter__(self):
        self._depth += 1
        if self.enabled and self._p is None:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(TextColumn(f"[bold]{self.label}"), BarColumn(), MofNCompleteColumn(),
                               TimeElapsedColumn(), _EtaColumn(self), TextColumn("{task.fields[stage]}"),
                               TextColumn("{task.fields[last]}"), console=self.console, transient=False)
            self._p.start()
            self._task = self._p.add_task(self.label, total=self.total, completed=self.completed,
                                          stage=self.stage_name, last=self._last)
        return self

    def __exit__(self, *exc):
        self._depth -= 1
        if self._depth == 0 and self._p is not None:
            self._refresh()
            self._p.stop()
            self._p = self._task = None

    def _refresh(self) -> None:
        if self._p is not None:
            self._p.update(self._task, total=self.total, completed=self.completed, stage=self.stage_name,
                           last=self._last)


def _eta_text(seconds: float | None) -> str:
    if seconds is None:
        return "ETA -:--:--"
    s = int(round(seconds))
    return f"ETA {s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _EtaColumn(owner: CampaignProgress):
    """A rich column showing ``owner.eta_s()`` (counts down between finished simulations)."""
    from rich.progress import ProgressColumn
    from rich.text import Text

    class EtaColumn(ProgressColumn):
        def render(self, task):
            return Text(_eta_text(owner.eta_s()), style="progress.remaining")

    return EtaColumn()
