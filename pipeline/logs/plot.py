"""Decoded signals of a log over time, one axis per unit: ``scorpio plot`` (like
``cantools plot``, for every log the readers take).

:func:`log_signals` gets the named signals with their units:

- a CAN log with ``dbc``: DBC signals (``Signal`` or ``Message.Signal``), in the DBC's
  units, decoded by :class:`~scorpio.pipeline.logs.decode.Decoder`;
- any log with ``signal_map``: canonical channels (``gyro_y``, ...) in canonical units,
  through :func:`~scorpio.pipeline.logs.signal_map.load_channels`;
- a table log (MCAP, ROS 2 bag, CSV) without a map: fields, as ``topic:field`` or just
  ``field`` when one topic has it; units from CSV ``Name (unit)`` headers.

:func:`plot_signals` draws them with matplotlib, one subplot per unit, time in s from the
first sample shown.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.errors import ConfigError
from scorpio.pipeline.logs.readers import CanChunk, open_log
from scorpio.pipeline.output import output_file

Series = dict[str, tuple[np.ndarray, np.ndarray, str]]  # name -> (t_ns, values, unit)


def log_signals(log: str | Path, names: list[str], dbc: str | Path | None = None,
                signal_map: str | Path | None = None) -> Series:
    """The named signals of ``log``: ``{name: (timestamps_ns, values, unit)}``.

    Raises
    ------
    ConfigError
        A name the DBC, the map or the log does not have; a CAN log without a DBC.
    """
    if not names:
        raise ConfigError("plot: name at least one signal")
    if signal_map is not None:
        from scorpio.pipeline.logs.signal_map import CANONICAL, load_channels, load_signal_map

        smap = load_signal_map(signal_map)
        for n in names:
            if n not in smap.channels:
                raise ConfigError(f"{smap.path}: no channel {n!r} in the map (channels: "
                                  f"{', '.join(smap.channels)})")
        smap.channels = {k: v for k, v in smap.channels.items() if k in names}
        data = load_channels(log, smap, dbc=dbc)
        return {n: (*data.channels[n], CANONICAL.get(n, "1"))
                for n in names if n in data.channels}
    reader = open_log(log)
    if reader.kind == "can":
        reader.close()
        if dbc is None:
            raise ConfigError(f"{log}: a CAN log needs --dbc (or --signal-map) to plot "
                              "signals; scorpio info lists its IDs")
        return _can_signals(log, names, dbc)
    return _table_signals(reader, names)


def _can_signals(log: str | Path, names: list[str], dbc: str | Path) -> Series:
    from scorpio.pipeline.logs.decode import Decoder, load_dbc

    db = load_dbc(dbc)
    wanted: dict[str, list[tuple[str, str, str]]] = {}  # message -> (label, signal, unit)
    for n in names:
        msg_name, _, sig_name = n.rpartition(".")
        hits = [(m, s) for m in db.messages for s in m.signals
                if s.name == sig_name and (not msg_name or m.name == msg_name)]
        if not hits:
            raise ConfigError(f"{dbc}: {n!r} is not a signal of the DBC")
        m, s = hits[0]
        wanted.setdefault(m.name, []).append((n, s.name, s.unit or ""))
    dec = Decoder(db, only=list(wanted))
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    with open_log(log) as reader:
        for chunk in reader:
            assert isinstance(chunk, CanChunk)
            for blk in dec.decode_chunk(chunk).values():
                for label, sig, _ in wanted.get(blk.name, []):
                    parts.setdefault(label, []).append(
                        (blk.timestamps_ns, np.asarray(blk.columns[sig], np.float64)))
    units = {label: unit for lst in wanted.values() for label, _, unit in lst}
    return {label: (np.concatenate([t for t, _ in p]), np.concatenate([v for _, v in p]),
                    units[label]) for label, p in parts.items()}


def _table_signals(reader: Any, names: list[str]) -> Series:
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    units: dict[str, str] = {}
    seen: dict[str, set[str]] = {}
    with reader:
        for chunk in reader:
            seen.setdefault(chunk.topic, set()).update(chunk.columns)
            for n in names:
                topic, sep, fld = n.rpartition(":")
                if sep and topic != chunk.topic:
                    continue
                col = _column(fld, chunk.columns)
                if col is None:
                    continue
                parts.setdefault(n, []).append(
                    (chunk.timestamp_ns, np.asarray(chunk.columns[col], np.float64)))
                from scorpio.pipeline.logs.readers.csv_table import split_unit

                units[n] = chunk.units.get(col) or split_unit(col)[1] or ""
    for n in names:
        if n not in parts:
            known = "; ".join(f"{t}: {', '.join(sorted(c)[:8])}" for t, c in seen.items())
            raise ConfigError(f"{reader.path}: no field {n!r} in the log (use topic:field; "
                              f"{known[:300]})")
    return {n: (np.concatenate([t for t, _ in p]), np.concatenate([v for _, v in p]),
                units[n]) for n, p in parts.items()}


def _column(name: str, columns: Any) -> str | None:
    from scorpio.pipeline.logs.signal_map import find_column

    return find_column(name, columns)


def plot_signals(series: Series, out: str | Path, start: float | None = None,
                 stop: float | None = None, title: str = "",
                 inputs: Sequence[Path | str | None] = ()) -> Path:
    """Draw ``series`` over time, one subplot per unit, into ``out`` (PNG, SVG, PDF).

    ``start`` / ``stop`` cut the time axis, in s from the first sample of all series.
    The file is written under the output policy for one file
    (:func:`scorpio.pipeline.output.output_file`: never a file scorpio did not write, a
    link, a path inside a run directory or one of ``inputs``), atomically.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = min(int(t.min()) for t, _, _ in series.values() if len(t))
    by_unit: dict[str, list[str]] = {}
    for name, (_, _, unit) in series.items():
        by_unit.setdefault(unit, []).append(name)
    fig, axes = plt.subplots(len(by_unit), 1, sharex=True, squeeze=False,
                             figsize=(9, 2.4 * len(by_unit) + 0.6))
    for ax, (unit, names) in zip(axes[:, 0], by_unit.items(), strict=True):
        for name in names:
            t_ns, v, _ = series[name]
            order = np.argsort(t_ns, kind="stable")
            t = (t_ns[order] - t0) / 1e9
            keep = np.ones(len(t), bool)
            if start is not None:
                keep &= t >= start
            if stop is not None:
                keep &= t < stop
            ax.plot(t[keep], v[order][keep], label=name, linewidth=0.9)
        ax.set_ylabel(unit or "(no unit)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1, 0].set_xlabel("time (s)")
    if title:
        axes[0, 0].set_title(title)
    fig.tight_layout()
    out = Path(out)
    try:
        with output_file(out, "plot", inputs=inputs) as tmp:
            fig.savefig(tmp, dpi=110)
    except ValueError as exc:  # matplotlib: a suffix it has no writer for
        raise ConfigError(f"{out}: cannot write the plot ({exc})") from None
    finally:
        plt.close(fig)
    return out
