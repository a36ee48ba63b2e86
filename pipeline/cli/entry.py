"""Entry point of the ``scorpio`` console script and of ``python -m scorpio.pipeline``.

It imports the command line inside the Ctrl-C handling, so that an interrupt during the
imports (typer, pandas, pyarrow take a few hundred milliseconds) also ends with the
documented one-line message and exit status 130, and it makes sure that the status the
command asked for is the one the process ends with (:func:`_keep_exit_status`).
"""

# Nothing else is imported at module level: the time between the start of the import of
# this module and the ``try`` below is a window in which a Ctrl-C gives a traceback.
import sys

#: Set by :func:`_on_sigint` at each Ctrl-C (the handler from the imports to the end).
_interrupted: list[bool] = []


def _on_sigint(signum: int, frame: object) -> None:
    """Python's own Ctrl-C behaviour (raise KeyboardInterrupt), remembered.

    A KeyboardInterrupt raised while CPython runs a callback of its own — an import
    lock's weakref callback, a ``__del__`` — is printed as "Exception ignored in ..."
    and lost, and the command went on running (one CI failure of test_entry); raised
    in Python code that a C function calls and whose errors it clears (an attribute
    lookup that may fail, a lazy module ``__getattr__``), it is lost without a word
    (another CI failure: a Ctrl-C during the command modules' imports, exit 0). The
    flag lets :func:`main` see such an interrupt once the imports are done, and once
    the command has ended. Installed for the whole command: it is otherwise what
    Python's own handler does.
    """
    _interrupted.append(True)
    raise KeyboardInterrupt


def _unraisable(unraisable: object) -> None:
    """``sys.unraisablehook``: silent for a KeyboardInterrupt that :func:`_on_sigint`
    raised inside one of CPython's own callbacks (an import lock's weakref callback):
    the interrupt is remembered and ends the command with the one line ``interrupted``,
    so CPython's "Exception ignored in ... Traceback" would only be noise on stderr (a
    CI failure of test_faults). Everything else goes to Python's own hook."""
    if isinstance(getattr(unraisable, "exc_value", None), KeyboardInterrupt) and _interrupted:
        return
    sys.__unraisablehook__(unraisable)


def main(argv: "list[str] | None" = None) -> None:
    """Run the ``scorpio`` command line with ``argv`` (default ``sys.argv[1:]``)."""
    try:
        try:
            # _signal, not signal: the C module imports nothing (signal.py imports enum)
            import _signal

            sys.unraisablehook = _unraisable
            _signal.signal(_signal.SIGINT, _on_sigint)
            from scorpio.pipeline.cli.app import _register_all
            from scorpio.pipeline.cli.app import main as run

            _register_all()  # the command modules' imports, under the same handling
            if _interrupted:  # an interrupt that was swallowed during the imports
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            _exit_interrupted()
        code: object = 0
        try:
            run(argv)
        except SystemExit as exc:
            code = exc.code
        if _interrupted and code in (0, None):
            # the command ran to its end although Ctrl-C was pressed: the interrupt was
            # swallowed on the way (see _on_sigint); what it wrote is complete, and the
            # status says that the user interrupted it
            _exit_interrupted("interrupted (the command had finished: its output is "
                              "complete)")
        sys.exit(code)
    finally:
        _keep_exit_status()


def _exit_interrupted(message: str = "interrupted") -> None:
    from scorpio.errors import EXIT_INTERRUPTED

    print(message, file=sys.stderr)
    sys.exit(EXIT_INTERRUPTED)


def _keep_exit_status() -> None:
    """Undo CPython's "die by SIGINT after finalising" mark left by a caught Ctrl-C.

    CPython (3.8 to 3.13 at least) marks the process to end by SIGINT once finalised
    whenever a KeyboardInterrupt leaves an ``exec``/``eval`` of a *string*, even if
    the interrupt is then caught (``run_eval_code_obj`` in ``Python/pythonrun.c``).
    ``dataclasses`` and ``collections.namedtuple`` build their methods that way, and
    typer imports pydantic while it parses the arguments, so a Ctrl-C there ended the
    process by SIGINT (status -2 for ``subprocess``) although typer or
    :func:`scorpio.pipeline.cli.app.main` had asked for exit 130 (one CI failure; about
    one interrupt in twenty that lands in the imports). The same function clears the
    mark before it evaluates anything, so evaluating an empty string here clears it;
    there is no public API for it.
    """
    exec("")  # see the docstring: clears the mark, runs nothing
