"""``scorpio tune CONTROLLER``: the multi-objective tuning study of a controller."""

from __future__ import annotations

import shlex
from pathlib import Path

import typer

from scorpio.errors import ConfigError
from scorpio.pipeline.cli import options as opts
from scorpio.pipeline.cli._common import Json, print_json


def register(app: typer.Typer) -> None:
    """Add the ``tune`` command."""

    @app.command("tune", no_args_is_help=True)
    def tune(
        controller: str = typer.Argument(..., help="anc, pid, lqr or an ANC ablation "
                                         "(the tables of data/tuning/spaces.toml)"),
        budget: int = typer.Option(..., "--budget", help="closed-loop evaluations (the same "
                                   "for every controller; above 20000 only with --yes)"),
        seed: int = typer.Option(0, "--seed", help="sampler seed in [0, 2**32 - 1] (same "
                                 "seed, same study)"),
        out: Path = typer.Option(..., "--out", help="study directory (new or empty)"),
        lockstep: opts.Lockstep = True,
        workers: opts.Workers = None,
        scheduler: opts.Scheduler = None,
        dask_local: opts.DaskLocal = None,
        resume: bool = typer.Option(False, "--resume", help="continue the study in --out"),
        keep_runs: bool = typer.Option(False, "--keep-runs", help="keep every run directory "
                                       "under OUT/batches (default: removed once read)"),
        yes: bool = typer.Option(False, "--yes", help="run a budget above 20000 "
                                 "evaluations (hours of CPU)"),
        json_out: Json = False,
    ) -> None:
        """Tune a controller: multi-objective search (optuna TPE) of start-up effort vs
        disturbance rejection over its box in data/tuning/spaces.toml; writes
        OUT/trials.parquet, front.parquet, study.json, selected.toml and front.png.
        The estimated time is said on stderr before a study of more than a minute."""
        import os
        import sys

        from scorpio.pipeline.tuning.study import (
            check_budget,
            check_seed,
            estimate_seconds,
            format_duration,
            run_study,
            tunable,
        )

        names = tunable()
        if controller not in names:
            raise ConfigError(f"tune: unknown controller {controller!r} "
                              f"(tunable: {', '.join(names)})")
        opts.check_positive(workers=workers, dask_local=dask_local, budget=budget)
        check_budget(budget, yes=yes)
        check_seed(seed)
        if sum(x is not None for x in (workers, scheduler, dask_local)) > 1:
            raise ConfigError("choose one of --workers, --scheduler, --dask-local")
        if scheduler is not None:  # the batch engine's one check, before the study starts
            from scorpio.pipeline.batch.engine import check_scheduler, probe_scheduler

            probe_scheduler(check_scheduler(scheduler))
        n_workers = workers or dask_local or (None if scheduler else os.cpu_count() or 1)
        seconds = estimate_seconds(budget, n_workers or 1)
        if seconds > 60:
            on = f"{n_workers} workers" if n_workers else "one worker of the scheduler"
            print(f"tune {controller}: {budget} evaluations, about {format_duration(seconds)} "
                  f"on {on} (estimated; the progress bar's ETA follows)", file=sys.stderr)
        executor = {k: v for k, v in (("workers", workers), ("scheduler", scheduler),
                                      ("dask_local", dask_local)) if v is not None}
        executor["lockstep"] = lockstep
        command = (f"scorpio tune {shlex.quote(controller)} --budget {budget} --seed {seed}")
        bar = opts.progress_bar(f"tune {controller}")
        task = bar.add_task("evaluations", total=budget)

        def progress(n: int) -> None:
            # started on the first report, once the batch engine's workers are up
            if not bar.live.is_started:
                bar.start()
            bar.advance(task, n)

        info = opts.run_with_bar(
            bar, lambda: run_study(controller, budget, seed, out, executor=executor,
                                   resume=resume, keep_runs=keep_runs, command=command,
                                   progress=progress, temp_inside=True),
            f"interrupted: finished batches are kept in {out}; `{command} --out {out} "
            f"--resume` continues the study", stderr=True)  # stderr: docs/cli.md
        if json_out:
            print_json({"out": out, "study": out / "study.json",
                        "parameters": out / "selected.toml", **info})
            return
        pk = info["picked"]
        print(f"{info['n_trials']} evaluations, {info['n_feasible']} feasible (no fall, settled), "
              f"{info['n_front']} on the front; picked trial {pk['number']}: effort "
              f"{pk['effort']:.4g} A, rejection {pk['rejection']:.4g} rad; "
              f"study: {out / 'study.json'}, parameters: {out / 'selected.toml'}")
