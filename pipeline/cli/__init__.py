"""The ``scorpio`` command line: the entry point and one module per command group.

:mod:`~.entry` is the console script (Ctrl-C handling), :mod:`~.app` puts the typer app
together and maps the project's errors to one line and an exit code; :mod:`~.run`
(simulate, scenarios), :mod:`~.logs` (decode, reanalyze), :mod:`~.analysis` (compare,
paper), :mod:`~.batch`, :mod:`~.check` and :mod:`~.fmu` each register their commands.

May import everything. Nothing imports it: the library knows no command line.
"""
