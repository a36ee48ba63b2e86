"""``scorpio identify``: fit the plant to a robot from its recorded log."""

from __future__ import annotations

from pathlib import Path

import typer

from scorpio.pipeline.cli._common import FORCE_HELP, Json, print_json


def register(app: typer.Typer) -> None:
    """Add ``identify`` to the app."""

    @app.command()
    def identify(
        log: Path = typer.Argument(..., help="run directory, .parquet, .mcap, CAN log or .csv"),
        out: Path = typer.Option(..., "--out", help="output directory (new, empty, or "
                                 "written by scorpio identify before)"),
        signal_map: Path = typer.Option(None, "--signal-map", help="signal map of a "
                                        "foreign log"),
        dbc: Path = typer.Option(None, "--dbc", help="DBC of a foreign CAN log"),
        known: list[str] = typer.Option([], "--known", help="known FMU parameters, "
                                        "NAME=VALUE[,NAME=VALUE...] (default: "
                                        "fmu/variables.toml; M is known unless freed)"),
        free: list[str] = typer.Option([], "--free", help="also fit this parameter (M)"),
        window: float = typer.Option(None, "--window", help="output-error window, s "
                                     "(0.2 to 1.5; at most half the usable log; default "
                                     "1, a wheel input: 2 time constants of the body's "
                                     "unstable pole)"),
        do_validate: bool = typer.Option(False, "--validate", help="re-run the experiment "
                                         "closed loop with the identified and the nominal "
                                         "plant"),
        controller: str = typer.Option(None, "--controller", help="controller for "
                                       "--validate (default: the run's, from run.json)"),
        input: str = typer.Option("current", "--input", help="what drives the plant: "
                                  "current (motor currents), torque (tau_left/right), "
                                  "wheel_velocity or wheel_acceleration (the wheels' "
                                  "commanded speed/acceleration relative to the body)"),
        dt: float = typer.Option(None, "--dt", help="grid period, s (default: the log's "
                                 "own rate, the median sample interval of its IMU)"),
        strict: bool = typer.Option(False, "--strict", help="exit 3 when the axis and sign "
                                    "check finds something (the outputs are written)"),
        holdout: float = typer.Option(None, "--holdout", help="fit on the first 1-H of "
                                      "the usable log, report the prediction error on the "
                                      "last H (0.1 to 0.5; with --validate and a wheel "
                                      "input: 0.3)"),
        force: bool = typer.Option(False, "--force", help=FORCE_HELP),
        json_out: Json = False,
    ) -> None:
        """Identify L, J_p, K_m, frictions, balance offset and gyro bias from a log
        (--input wheel_velocity|wheel_acceleration: L, J_p, the drive's gain and lag,
        the balance offset and gyro bias of a robot driven by its wheels' command).

        Writes identified.toml (an FMU parameter file for `scorpio simulate --plant`),
        identify.json, report.md and report.html into --out; one line per stage on
        stderr, the grid's period (the log's own rate, or --dt) and the axis and sign
        check's findings as warnings. Exit status 2 on bad input (a needed channel
        missing is named, a --known value outside its physical range, a --window or time
        unit out of range), 3 if the log was damaged (the part read before the damage is
        identified and written) or, with --strict, if the axis check found something, 4
        if a validation run failed.
        """
        import sys
        import time

        from rich.console import Console
        from rich.table import Table

        from scorpio.errors import EXIT_PARTIAL
        from scorpio.pipeline.identify import report as rep
        from scorpio.pipeline.metrics import display_unit_of
        from scorpio.pipeline.output import claim_output

        # the output policy before any work: never replace what scorpio did not write
        claim_output(out, "identify", force=force, create=False,
                     inputs=[p for p in (log, dbc, signal_map) if p is not None])
        t0 = time.perf_counter()

        def stage(text: str) -> None:
            # one line per stage on stderr (stdout holds the table or the --json document)
            print(f"identify [{time.perf_counter() - t0:5.1f} s]: {text}", file=sys.stderr,
                  flush=True)

        if dt is not None:
            from scorpio.pipeline.reanalysis.source import check_period

            check_period(dt, None, "the log")  # <= 0: one line, before the log is read
        known_values = rep.parse_known(known)
        names = [p for item in free for p in item.split(",") if p]
        # with no controller to replay (a wheel command), --validate is the hold-out check
        replay = do_validate and input in ("current", "torque")
        if do_validate and not replay and holdout is None:
            holdout = 0.3
        result = rep.identify(log, dbc, signal_map, known_values, names, window_s=window,
                              progress=stage, input=input, holdout=holdout, dt=dt)
        g = result["method"]["grid"]
        stage(f"grid {g['period_s'] * 1e3:g} ms ({g['from']})")
        # the axis and sign check: warnings, or with --strict errors and exit 3 (the
        # outputs are written, as for a damaged log)
        for a in result["axis_findings"]:
            print(f"{'error' if strict else 'warning'}: {log}: {a['message']}",
                  file=sys.stderr)
        if replay:
            result["validation"] = rep.validate(result, controller, progress=stage)
        fmu_s = result.get("validation", {}).get("time_s", 0.0)
        result["time"]["validation_s"] = fmu_s
        stage(f"writing {out}")
        rep.write_outputs(result, out)
        stage("done")
        if json_out:
            print_json({"out": out, **rep.jsonable(result)})  # identify.json's content
        table = Table("parameter", "value", "95 % interval", "identifiable",
                      header_style="bold")
        for n, p in result["parameters"].items():
            unit, k = display_unit_of(p["unit"])  # angles in degrees, as every table
            table.add_row(rep.LABELS.get(n, n), f"{p['value'] * k:.6g} {unit}",
                          f"[{p['ci95'][0] * k:.5g}, {p['ci95'][1] * k:.5g}]",
                          "yes" if p["identifiable"] else "NO")
        if not json_out:
            Console().print(table)
        if "validation" in result and not json_out:
            v = result["validation"]
            print(f"validation pitch NRMSE: identified {v['identified']['pitch_nrmse']:.4f}, "
                  f"nominal {v['nominal']['pitch_nrmse']:.4f}"
                  + (f" (ratio {v['pitch_ratio_note']})" if v["pitch_ratio"] is None else ""))
        if "holdout" in result and not json_out:
            h = result["holdout"]
            if h.get("windows"):
                print(f"holdout (last {h['fraction']:g} of the log, not fitted) NRMSE: "
                      + ", ".join(f"{c} {v:.4f}" for c, v in h["nrmse"].items())
                      + " (fitted part: "
                      + ", ".join(f"{c} {v:.4f}" for c, v in h["nrmse_fit"].items()) + ")")
            else:
                print(f"holdout: {h['note']}")
        if not json_out:
            print(f"output: {out}")
        if result["partial"]:
            print(f"error: damaged log {result['log']}: {result['partial']}; identified "
                  f"from the {result['method']['samples_usable'] * g['period_s']:.1f} s "
                  "read before the damage", file=sys.stderr)
            raise typer.Exit(EXIT_PARTIAL)
        if strict and result["axis_findings"]:
            raise typer.Exit(EXIT_PARTIAL)
