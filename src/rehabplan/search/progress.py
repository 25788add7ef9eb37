"""A rich progress bar as a search callback (the only module of the search that uses rich)."""

from __future__ import annotations

from types import TracebackType
from typing import TYPE_CHECKING, Literal

from rehabplan.search.result import GenerationRecord

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress, TaskID


Count = Literal["generations", "evaluations"]
"""What a progress bar counts: generations (the GA, against its generation cap) or evaluated
plans (CMA-ES, against its evaluation budget)."""


class RichProgress:
    """Shows the generations or evaluations done, best E, share feasible and elapsed time
    while a search runs.

    Use as a context manager around :func:`~rehabplan.search.driver.search`::

        with RichProgress(200) as progress:
            result = search(problem, GeneticAlgorithm(), seed=1,
                            termination=paper_termination(200), callback=progress)

    Parameters
    ----------
    total : int or None
        Length of the bar: the generation cap (``count="generations"``) or the evaluation
        budget (``count="evaluations"``); ``None`` shows no total.
    count : {"generations", "evaluations"}
        What the bar counts: completed generations, or plans evaluated so far (the record's
        ``evaluations``; the bar stops at ``total`` when the last generation overshoots it).
    description : str
        Label in front of the bar.
    console : rich.console.Console or None
        Where to draw; ``None`` is rich's default console (stderr/stdout terminal).
    """

    def __init__(
        self,
        total: int | None = None,
        *,
        count: Count = "generations",
        description: str = "search",
        console: Console | None = None,
    ) -> None:
        if count not in ("generations", "evaluations"):
            raise ValueError(f"count must be 'generations' or 'evaluations', got {count!r}")
        self._total = total
        self._count = count
        self._description = description
        self._console = console
        self._progress: Progress | None = None
        self._task: TaskID | None = None

    def __enter__(self) -> RichProgress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        self._progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("best E {task.fields[best]}"),
            TextColumn("feasible {task.fields[feasible]}"),
            TextColumn("{task.fields[elapsed]}"),
            console=self._console,
        )
        self._progress.start()
        self._task = self._progress.add_task(
            self._description, total=self._total, best="-", feasible="-", elapsed="0.0 s"
        )
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self._progress is not None:
            self._progress.stop()
        self._progress = None
        self._task = None

    def __call__(self, record: GenerationRecord) -> None:
        """Show one generation's record."""
        if self._progress is None or self._task is None:
            raise RuntimeError("RichProgress must be used inside a 'with' block")
        best = f"{record.best_fitness:.6g}"
        if not record.feasible:
            best += f" (violation {record.best_violation:.3g})"
        done = record.generation if self._count == "generations" else record.evaluations
        if self._total is not None:
            done = min(done, self._total)
        self._progress.update(
            self._task,
            completed=done,
            best=best,
            feasible=f"{record.share_feasible:.0%}",
            elapsed=f"{record.elapsed_s:.1f} s",
        )
