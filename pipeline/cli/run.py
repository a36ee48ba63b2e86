"""``scorpio simulate`` and ``scorpio scenarios``."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import typer

from scorpio.config import check_seed, check_set_keys, parse_assignments
from scorpio.errors import EXIT_INTERRUPTED, EXIT_RUN_FAILED, ConfigError
from scorpio.pipeline.cli._common import FORCE_HELP, Json, print_json
from scorpio.pipeline.logs.catalog import CAN_WRITE_FORMATS
from scorpio.pipeline.output import claim_file, claim_output, safe_name


def _progress_callback(console, label: str):
    """A progress bar that only appears once a run has taken more than a second."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    state = {"t0": time.perf_counter(), "bar": None, "task": None}

    def cb(k: int, n: int) -> None:
        if state["bar"] is None:
            if time.perf_counter() - state["t0"] < 1.0:
                return
            bar = Progress(TextColumn(label), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                           TimeRemainingColumn(), console=console, transient=True)
            bar.start()
            state["bar"], state["task"] = bar, bar.add_task(label, total=n)
        state["bar"].update(state["task"], completed=k)
        if k >= n:
            state["bar"].stop()

    def stop() -> None:
        if state["bar"] is not None:
            state["bar"].stop()

    return cb, stop


def summary_table(rows: list[tuple[str, object]]):
    """A two-column rich table of a run's headline figures."""
    from rich.table import Table

    table = Table(show_header=True, header_style="bold")
    table.add_column("run")
    for name, _ in rows[0][1]:
        table.add_column(name, justify="right")
    for label, cells in rows:
        table.add_row(label, *[c for _, c in cells])
    return table


def headline_json(result) -> dict:
    """:meth:`RunResult.headline <scorpio.pipeline.sim.runner.RunResult.headline>` (the
    earlier name)."""
    return result.headline()


def headline(result) -> list[tuple[str, str]]:
    """:meth:`RunResult.headline_text <scorpio.pipeline.sim.runner.RunResult.headline_text>`
    (the earlier name)."""
    return result.headline_text()


def write_output_csv(ts, variables: list[str], path: Path, claim: dict | None = None
                     ) -> None:
    """:func:`scorpio.pipeline.sim.runner.write_output_csv` (the earlier name)."""
    from scorpio.pipeline.sim.runner import write_output_csv as write

    write(ts, variables, path, claim)


def register(app: typer.Typer) -> None:
    """Add ``simulate`` and ``scenarios`` to the app."""

    @app.command()
    def simulate(
        scenario: str = typer.Argument(..., help="shipped scenario name or a .toml file"),
        controller: str = typer.Option("anc", "--controller", "-c", help="anc, pid, lqr or lqi"),
        seed: int = typer.Option(0, "--seed", help="the run's seed (noise, random draws)"),
        set_: list[str] = typer.Option([], "--set", help="KEY=VALUE override: plant.M=180, "
                                       "ctl.attitude.k1=40, duration=5, push.0.peak=100"),
        out: Path = typer.Option(None, "--out", help="run directory "
                                 "(default runs/SCENARIO-CONTROLLER-sSEED)"),
        can_format: str = typer.Option("blf", "--can-format",
                                       help="CAN log format: " + ", ".join(CAN_WRITE_FORMATS)),
        logs: str = typer.Option("all", "--logs", help="all, mcap or none"),
        fmi_version: int = typer.Option(None, "--fmi-version", help="2 or 3"),
        plant: Path = typer.Option(None, "--plant", help="plant parameter file ([plant] "
                                   "table, e.g. scorpio identify's identified.toml); "
                                   "--set plant.NAME wins over it"),
        output_variables: list[str] = typer.Option(
            [], "--output-variables", help="timeseries columns for the CSV output, like "
            "fmpy's (repeatable or comma-separated)"),
        output_file: Path = typer.Option(
            None, "--output-file", help="CSV of time and --output-variables (default with "
            "--output-variables: RUN_DIR/outputs.csv)"),
        force: bool = typer.Option(False, "--force", help=FORCE_HELP),
        json_out: Json = False,
    ) -> None:
        """Run one closed-loop co-simulation and write its run directory."""
        from rich.console import Console

        from scorpio.pipeline.sim import scenario as scenario_mod
        from scorpio.pipeline.sim.runner import set_prefixes
        from scorpio.pipeline.sim.runner import simulate as run

        if can_format not in CAN_WRITE_FORMATS:
            raise ConfigError(f"--can-format: expected one of {', '.join(CAN_WRITE_FORMATS)}, "
                              f"got {can_format!r}")
        if fmi_version not in (None, 2, 3):
            raise ConfigError(f"--fmi-version: expected 2 or 3, got {fmi_version}")
        check_seed(seed)
        overrides = parse_assignments(set_)
        check_set_keys(overrides, set_prefixes(controller))
        if plant is not None:
            from scorpio.pipeline.sim.plant_file import plant_overrides

            overrides = {**plant_overrides(plant), **overrides}
        path = scenario_mod.find(scenario)
        # a scenario given by path (with or without .toml) is named by its file's stem:
        # the default run directory is always under runs/, never beside the file
        by_path = scenario.endswith(".toml") or "/" in scenario or os.sep in scenario
        name = safe_name(Path(scenario).stem if by_path else scenario)
        out = out or Path("runs") / safe_name(f"{name}-{controller}-s{seed}")
        inputs = [p for p in (path if isinstance(path, Path) else None, plant)
                  if p is not None]
        claim_output(out, "simulate", force=force, create=False, inputs=inputs)
        # --output-file: claimed before the run (a refusal costs nothing and changes
        # nothing); never the scenario or plant file read, nor inside the run directory
        # (which the CSV would mix with: RUN_DIR/outputs.csv is the default without it)
        csv_claim = None
        if output_file is not None:
            csv_claim = {"force": force, "inputs": inputs, "outputs": [out]}
            claim_file(output_file, "simulate", **csv_claim)
        console = Console(stderr=True)
        cb, stop = _progress_callback(console, f"{name} / {controller}")
        try:
            result = run(scenario, controller, seed, overrides, out, fmi_version=fmi_version,
                         logs=logs, can_format=can_format, progress=cb)
        finally:
            stop()
        target = None
        if output_variables or output_file is not None:
            target = output_file or Path(result.path) / "outputs.csv"
            write_output_csv(result.timeseries, output_variables, target, csv_claim)
        if json_out:
            print_json({"scenario": name, "controller": controller, "seed": seed,
                        "run_dir": result.path, "output_file": target,
                        **headline_json(result)})
        else:
            Console().print(summary_table([(f"{name} / {controller} / seed {seed}",
                                            headline(result))]))
            print(f"run directory: {result.path}")
            if target is not None:
                print(f"output file: {target}")
        # with --json, stdout holds the JSON document alone: the status line goes to stderr
        where = sys.stderr if json_out else sys.stdout
        if result.status == "interrupted":
            print("interrupted: the run directory holds what ran, flagged 'interrupted'",
                  file=where)
            raise typer.Exit(EXIT_INTERRUPTED)
        if result.status == "failed":
            print(f"error: run failed: {result.error}", file=where)
            raise typer.Exit(EXIT_RUN_FAILED)

    @app.command()
    def scenarios(json_out: Json = False) -> None:
        """List the shipped scenarios with their one-line descriptions."""
        from rich.console import Console
        from rich.table import Table

        from scorpio.config import load_toml
        from scorpio.pipeline.sim.scenario import available

        rows = []
        for name, path in available().items():
            raw = load_toml(path)
            rows.append({"name": name, "duration_s": raw.get("duration"),
                         "description": raw.get("description", ""), "file": path})
        if json_out:
            print_json(rows)
            return
        table = Table("scenario", "duration", "description", header_style="bold")
        for r in rows:
            d = r["duration_s"]
            table.add_row(r["name"], f"{'?' if d is None else d} s", r["description"])
        Console().print(table)
