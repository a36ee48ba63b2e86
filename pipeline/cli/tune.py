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
        controller: str = typer.Argument(..., help="anc, pid, lqr, lqi or an ANC ablation "
                                         "(the tables of data/tuning/spaces.toml)"),
        budget: int = typer.Option(..., "--budget", help="at most this many closed-loop "
                                   "evaluations per seed; the study stops earlier once it "
                                   "has converged (above 20000 only with --yes)"),
        seed: int = typer.Option(0, "--seed", help="sampler seed in [0, 2**32 - 1] (same "
                                 "seed, same study)"),
        out: Path = typer.Option(..., "--out", help="study directory (new or empty)"),
        seeds: int = typer.Option(2, "--seeds", help="1 or 2: with 2, a second study with "
                                  "seed + 1 runs into OUT/seedN and the two are compared "
                                  "(convergence criterion 5)"),
        min_evaluations: int = typer.Option(200, "--min-evaluations", help="the "
                                            "hypervolume criterion is read from this many "
                                            "evaluations on"),
        plant: Path = typer.Option(None, "--plant", help="plant parameter file ([plant] "
                                   "table, e.g. scorpio identify's identified.toml): every "
                                   "evaluation runs on it (as scorpio simulate --plant; the "
                                   "scenarios' events still act); recorded in study.json"),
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
        """Tune a controller until its study converges: multi-objective search (optuna
        TPE) of start-up effort vs disturbance rejection over its box in
        data/tuning/spaces.toml, then a CMA-ES refinement from every front point, the
        pick's one-parameter neighbours and its box edges (widened when the pick sits at
        one), and a second seed; each reading is printed on stderr as it goes. Writes
        OUT/trials.parquet, front.parquet, study.json (with its convergence report),
        selected.toml and front.png (and OUT/seedN/ for the second seed); with --plant,
        OUT/plant.json. The estimated time is said on stderr before a study of more than
        a minute."""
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
        opts.check_positive(workers=workers, dask_local=dask_local, budget=budget,
                            min_evaluations=min_evaluations)
        if seeds not in (1, 2):
            raise ConfigError(f"--seeds: expected 1 or 2, got {seeds}")
        check_budget(budget, yes=yes)
        check_seed(seed)
        plant_line = None
        if plant is not None:  # a missing or bad file: one line, exit 2, nothing written
            from scorpio.pipeline.sim.plant_file import plant_record, plant_text

            plant_line = f"tune {controller}: plant {plant_text(plant_record(plant))}"
        if sum(x is not None for x in (workers, scheduler, dask_local)) > 1:
            raise ConfigError("choose one of --workers, --scheduler, --dask-local")
        if scheduler is not None:  # the batch engine's one check, before the study starts
            from scorpio.pipeline.batch.engine import check_scheduler, probe_scheduler

            probe_scheduler(check_scheduler(scheduler))
        n_workers = workers or dask_local or (None if scheduler else os.cpu_count() or 1)
        seconds = estimate_seconds(budget * seeds, n_workers or 1)
        if seconds > 60:
            on = f"{n_workers} workers" if n_workers else "one worker of the scheduler"
            print(f"tune {controller}: at most {budget} evaluations x {seeds} seeds, about "
                  f"{format_duration(seconds)} "
                  f"on {on} (estimated; the progress bar's ETA follows)", file=sys.stderr)
        executor = {k: v for k, v in (("workers", workers), ("scheduler", scheduler),
                                      ("dask_local", dask_local)) if v is not None}
        executor["lockstep"] = lockstep
        command = (f"scorpio tune {shlex.quote(controller)} --budget {budget} --seed {seed}"
                   + (f" --seeds {seeds}" if seeds != 2 else "")
                   + (f" --min-evaluations {min_evaluations}" if min_evaluations != 200 else ""))
        # study.json's command gets the plant it was started with from run_study; the
        # line that says how to resume names the one given now
        again = command + (f" --plant {shlex.quote(str(plant))}" if plant is not None else "")
        if plant_line is not None:
            print(plant_line, file=sys.stderr)
        bar = opts.progress_bar(f"tune {controller}")
        task = bar.add_task("evaluations", total=budget * seeds)

        def say(line: str) -> None:
            bar.console.print(line, markup=False, highlight=False)

        def progress(n: int) -> None:
            # started on the first report, once the batch engine's workers are up
            if not bar.live.is_started:
                bar.start()
            bar.advance(task, n)

        info = opts.run_with_bar(
            bar, lambda: run_study(controller, budget, seed, out, executor=executor,
                                   resume=resume, keep_runs=keep_runs, command=command,
                                   progress=progress, temp_inside=True, seeds=seeds,
                                   min_evaluations=min_evaluations, say=say,
                                   plant=plant),
            f"interrupted: finished batches are kept in {out}; `{again} --out {out} "
            f"--resume` continues the study", stderr=True)  # stderr: docs/cli.md
        if json_out:
            print_json({"out": out, "study": out / "study.json",
                        "parameters": out / "selected.toml", **info})
            return
        pk = info["picked"]
        c = info["convergence"]
        for k, v in c["criteria"].items():
            mark = "met" if v["met"] is True else "NOT met" if v["met"] is False else "not run"
            print(f"  {k}: {mark} - {v['detail']}")
        print(f"{controller}: {'converged' if c['converged'] else 'NOT converged'} "
              f"({c['evaluations']} evaluations)")
        if info.get("plant"):
            from scorpio.pipeline.sim.plant_file import plant_text

            print(f"plant: {plant_text(info['plant'])}")
        print(f"{info['n_trials']} evaluations, {info['n_feasible']} feasible (no fall, settled), "
              f"{info['n_front']} on the front; picked trial {pk['number']}: effort "
              f"{pk['effort']:.4g} A, rejection {pk['rejection']:.4g} rad; "
              f"study: {out / 'study.json'}, parameters: {out / 'selected.toml'}")
