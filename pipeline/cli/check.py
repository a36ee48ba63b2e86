"""``scorpio check``: metric regression gate against a committed baseline.

Exit status: 0 nothing regressed, 1 a metric regressed — or, with ``--strict``, the
baseline is out of date (metrics the code computes that it lacks, entries the code no
longer produces, improvements beyond tolerance): the gate failed, the check itself was
made —, 2 the check could not be made (missing runs, a baseline of another batch, an
unreadable file — each named).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer

from scorpio.errors import EXIT_REGRESSION
from scorpio.pipeline.cli._common import Json, print_json


def _with_overrides(spec, sets: list[str]):
    """:func:`scorpio.pipeline.analysis.regression.with_overrides` (its earlier name)."""
    from scorpio.pipeline.analysis.regression import with_overrides

    return with_overrides(spec, sets)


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

        res = chk.check(batch, baseline, results=results, junit=junit, markdown=markdown,
                        update_baseline=update_baseline, sets=set_, workers=workers)
        baseline = res.baseline
        if res.written:
            if json_out:
                print_json({"batch": res.batch, "baseline_written": baseline,
                            "runs": len(res.baseline_data["runs"])})
            else:
                print(f"baseline written: {baseline} ({len(res.baseline_data['runs'])} runs)")
            return
        comps, cov, stack, base = res.comparisons, res.coverage, res.stack, res.baseline_data
        checked, moved, reg, imp = res.checked, res.moved, res.regressions, res.improvements
        stale_baseline = res.stale_baseline
        if json_out:
            print_json({"batch": res.batch, "baseline": baseline, "checks": len(checked),
                        "moved": [{**dataclasses.asdict(c), "change": c.change}
                                  for c in moved],
                        "regressions": len(reg), "improvements": len(imp),
                        "missing": [list(x) for x in cov.missing],
                        "stale": [list(x) for x in cov.stale], "stack_differences": stack,
                        "strict": strict})
            if res.failed(strict):
                raise typer.Exit(EXIT_REGRESSION)
            return
        from rich.console import Console
        from rich.text import Text

        # plain lines of at most 80 columns (terminal_lines), never wrapped by rich
        console = Console(highlight=False)
        lines = chk.terminal_lines(comps)
        if lines:
            console.print(Text(f"scorpio check: {res.batch}", style="bold"), soft_wrap=True)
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
        print(f"scorpio check {res.batch}: {len(checked)} checks, {len(moved)} moved, "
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
        if res.failed(strict):
            raise typer.Exit(EXIT_REGRESSION)
