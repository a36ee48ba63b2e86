"""``scorpio check``: metric regression gate against a committed baseline.

Exit status: 0 nothing regressed, 1 a metric regressed — or, with ``--strict``, the
baseline is out of date (metrics the code computes that it lacks, entries the code no
longer produces, improvements beyond tolerance): the gate failed, the check itself was
made —, 2 the check could not be made (missing runs, a baseline of another batch, an
unreadable file — each named).
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path

import typer

from scorpio.config import check_choice, check_set_keys, parse_assignment
from scorpio.errors import EXIT_REGRESSION, ConfigError
from scorpio.pipeline.cli._common import Json, print_json


def _with_overrides(spec, sets: list[str]):
    """Apply ``--set [TARGET:]KEY=VALUE`` to the runs of a batch spec (labels kept).

    TARGET is a controller or a variant of the batch; without it an assignment applies to
    every run. A target that names no run of the batch, or a key that names no parameter
    of a run it applies to, is a one-line error (exit 2, :func:`check_set_keys`): a
    mistyped ``anx:`` must never leave every run unchanged and pass the check.
    """
    from scorpio.pipeline.batch.spec import RunSpec
    from scorpio.pipeline.sim.runner import set_prefixes

    targets = tuple(dict.fromkeys([*(r.controller for r in spec.runs),
                                   *(r.variant for r in spec.runs)]))
    parsed = []
    for s in sets:
        target = None
        if ":" in s.split("=", 1)[0]:
            target, s = s.split(":", 1)
            check_choice(target.strip(), targets, "controller or variant",
                         f"--set {target}:{s.split('=', 1)[0].strip()}")
            target = target.strip()
        key, value = parse_assignment(s)
        parsed.append((target, key, value))
    for target, key, value in parsed:
        ctls = tuple(dict.fromkeys(r.controller for r in spec.runs
                                   if target is None or target in (r.controller, r.variant)))
        bad = []
        for c in ctls:
            try:
                check_set_keys({key: value}, set_prefixes(c), target=target or "")
            except ConfigError as exc:
                bad.append((c, exc))
        if bad and target is None and len(bad) < len(ctls):
            good = [c for c in ctls if c not in {b for b, _ in bad}]
            raise ConfigError(
                f"--set {key}: a parameter of {', '.join(good)} only, not of "
                f"{', '.join(b for b, _ in bad)}: limit it with a prefix, e.g. --set "
                f"{good[0]}:{key}=VALUE (prefixes: {', '.join(targets)})")
        if bad:
            raise bad[0][1]
    runs = []
    for r in spec.runs:
        extra = {k: v for t, k, v in parsed if t is None or t in (r.controller, r.variant)}
        runs.append(RunSpec(r.label, r.scenario, r.controller, r.variant, r.seed,
                            {**r.overrides, **extra}))
    return dataclasses.replace(spec, runs=tuple(runs))


def _say(text: str) -> None:
    """Print a sentence in lines of at most 80 columns (a CI log, a terminal), broken
    between words only: a number or a name is never cut."""
    import textwrap

    print(textwrap.fill(text, 80, subsequent_indent="  ", break_long_words=False,
                        break_on_hyphens=False))


def register(app: typer.Typer) -> None:
    """Add ``check`` to the app."""

    @app.command()
    def check(
        batch: str = typer.Option("ci", "--batch", help="batch spec (name or .toml)"),
        baseline: Path = typer.Option(None, "--baseline",
                                      help="baseline JSON (default data/baselines/BATCH.json)"),
        results: Path = typer.Option(None, "--results", help="batch directory: results "
                                     "already computed there are reused, missing ones run"),
        junit: Path = typer.Option(None, "--junit", help="write a JUnit XML report"),
        markdown: Path = typer.Option(None, "--markdown", help="write a Markdown summary"),
        update_baseline: bool = typer.Option(False, "--update-baseline",
                                             help="write a new baseline from these results"),
        set_: list[str] = typer.Option([], "--set", help="[CONTROLLER:]KEY=VALUE override "
                                       "for the runs, e.g. anc:ctl.attitude.k1=5"),
        workers: int = typer.Option(None, "--workers", help="local worker processes"),
        strict: bool = typer.Option(False, "--strict", help="also fail (exit 1) when the "
                                    "baseline is out of date: metrics it lacks or no longer "
                                    "computed, improvements beyond tolerance"),
        json_out: Json = False,
    ) -> None:
        """Run the batch (or read its results) and compare its metrics with the baseline."""
        from scorpio.pipeline.analysis import regression as chk
        from scorpio.pipeline.batch import spec as batch_spec
        from scorpio.pipeline.batch.engine import run_batch

        spec = batch_spec.load(batch)
        spec = _with_overrides(spec, set_)
        baseline = baseline or batch_spec.BATCH_DIR.parent / "baselines" / f"{spec.name}.json"
        base = None
        if not update_baseline:
            base = chk.load_baseline(baseline)
            if base.get("batch") != spec.name or base.get("batch_spec_hash") != spec.spec_hash():
                raise chk.CheckError(
                    f"{baseline}: baseline of batch {base.get('batch')!r} "
                    f"(spec {base.get('batch_spec_hash')}), not of {spec.name!r} "
                    f"(spec {spec.spec_hash()}): choose the matching --baseline")
        # --junit / --markdown under the output policy for one file, claimed before the
        # batch runs: never a file scorpio did not write, a link, the baseline or a
        # path inside the results (or any run) directory
        from scorpio.pipeline.output import claim_file, output_file

        reports = [p for p in (junit, markdown) if p is not None]
        claim = {"inputs": [baseline, spec.source if spec.source else None],
                 "outputs": [results] if results is not None else []}
        for report in reports:
            claim_file(report, "check", **claim)
        if len(reports) == 2 and Path(junit).resolve() == Path(markdown).resolve():
            raise chk.CheckError(f"{junit}: both --junit and --markdown; give two files")
        tmp = None
        if results is None:
            tmp = tempfile.TemporaryDirectory(prefix="scorpio-check-")
            results = Path(tmp.name) / spec.name
        try:
            df = run_batch(spec, results, workers=workers, resume=True)
            info = json.loads((results / "batch.json").read_text())
        finally:
            if tmp is not None:
                tmp.cleanup()
        if update_baseline:
            tol = chk.load_tolerances()
            new = chk.make_baseline(df, spec.name, spec.spec_hash(), chk.code_stack(info), tol)
            chk.write_baseline(baseline, new)
            if json_out:
                print_json({"batch": spec.name, "baseline_written": baseline,
                            "runs": len(new["runs"])})
            else:
                print(f"baseline written: {baseline} ({len(new['runs'])} runs)")
            return
        comps = chk.check_against_baseline(df, base, str(baseline))
        cov = chk.coverage(df, base)
        comps += chk.coverage_comparisons(cov, df, base)
        stack = chk.stack_differences(base, chk.code_stack(info))
        notes = ([f"baseline written by other code ({base.get('created', '?')}): "
                  + ", ".join(stack)] if stack else [])
        checked = [c for c in comps if c.verdict not in ("missing", "stale")]
        moved = [c for c in comps if c.moved]
        reg = [c for c in comps if c.verdict == "regression"]
        imp = [c for c in comps if c.verdict == "improvement"]
        # --strict: the baseline must match the code, not only hold no regression
        stale_baseline = bool(imp or cov.missing or cov.stale)
        if junit:
            with output_file(junit, "check", **claim) as tmp_junit:
                chk.write_junit(tmp_junit, comps, spec.name)
        if markdown:
            with output_file(markdown, "check", **claim) as tmp_md:
                tmp_md.write_text(chk.markdown_summary(comps, spec.name, notes),
                                  encoding="utf-8")
        if json_out:
            print_json({"batch": spec.name, "baseline": baseline, "checks": len(checked),
                        "moved": [{**dataclasses.asdict(c), "change": c.change}
                                  for c in moved],
                        "regressions": len(reg), "improvements": len(imp),
                        "missing": [list(x) for x in cov.missing],
                        "stale": [list(x) for x in cov.stale], "stack_differences": stack,
                        "strict": strict})
            if reg or (strict and stale_baseline):
                raise typer.Exit(EXIT_REGRESSION)
            return
        from rich.console import Console
        from rich.text import Text

        # plain lines of at most 80 columns (terminal_lines), never wrapped by rich
        console = Console(highlight=False)
        lines = chk.terminal_lines(comps)
        if lines:
            console.print(Text(f"scorpio check: {spec.name}", style="bold"), soft_wrap=True)
        for ln in lines:
            style = ("red" if ln.rstrip().endswith("REGRESSION") else
                     "green" if ln.rstrip().endswith("improvement") else "")
            console.print(Text(ln, style=style), soft_wrap=True)
        if stack:  # one difference a line: "numpy 2.3.0 -> 2.4.6" is never broken
            print(f"baseline written by other code ({base.get('created', '?')}):")
            for d in stack:
                _say(f"  {d}")
        for n in cov.lines():
            _say(n)
        print(f"scorpio check {spec.name}: {len(checked)} checks, {len(moved)} moved, "
              f"{len(reg)} regressions")
        print(f"  {len(imp)} improvements beyond tolerance, {len(cov.missing)} missing from "
              f"the baseline, {len(cov.stale)} stale")
        if stale_baseline and not reg:
            _say("the baseline is out of date and nothing regressed: regenerate it with "
                 "`scorpio check --update-baseline`" + (" (--strict fails until then)"
                                                         if strict else ""))
        for c in reg:
            print(f"REGRESSION {c.label} {c.metric}:")
            print(f"    {c.values_line()}")
        if reg or (strict and stale_baseline):
            raise typer.Exit(EXIT_REGRESSION)
