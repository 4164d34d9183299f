"""Signal plots of a recording (``bench plot``), matplotlib with the Agg backend."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from bench.errors import RecordingError, UsageError
from bench.output_files import check_new_output, replacing_output
from bench.recording import events as ev
from bench.recording.inspection import procedure_name
from bench.recording.reader import Recording

_MARKED = {ev.PROCEDURE_START: "tab:green", ev.PROCEDURE_END: "tab:red",
           ev.COMMAND_SENT: "tab:gray", ev.COMMAND_ACK: "tab:blue", ev.ABORT: "black"}


def resolve_signal(rec: Recording, name: str) -> tuple[str, str]:
    """``Message.Signal`` or a ``Signal`` name that only one message has."""
    if "." in name:
        message, signal = name.split(".", 1)
        if message not in rec.codec.message_names:
            raise UsageError(f"expected a message of the recording's DBC, but got {message!r}")
        if signal not in rec.codec.payload_signals(message):
            raise UsageError(f"expected a signal of {message} "
                             f"({', '.join(rec.codec.payload_signals(message))}), "
                             f"but got {signal!r}")
        return message, signal
    owners = [m for m in rec.codec.message_names if name in rec.codec.payload_signals(m)]
    if not owners:
        raise UsageError(f"no message of the recording's DBC has a signal {name!r}")
    if len(owners) > 1:
        raise UsageError(f"signal {name!r} is ambiguous: write one of "
                         f"{', '.join(f'{m}.{name}' for m in owners)}")
    return owners[0], name


def procedure_span(rec: Recording, name: str) -> tuple[int | None, int | None]:
    starts = [e for e in rec.events(ev.PROCEDURE_START) if procedure_name(dict(e.fields)) == name]
    if not starts:
        known = sorted({p for e in rec.events(ev.PROCEDURE_START)
                        if (p := procedure_name(dict(e.fields))) is not None})
        raise UsageError(f"expected a procedure of the recording ({', '.join(known) or 'none'}), "
                         f"but got {name!r}")
    ends = [e for e in rec.events(ev.PROCEDURE_END) if procedure_name(dict(e.fields)) == name]
    return starts[0].drive_time_us, ends[-1].drive_time_us if ends else None


def image_formats() -> tuple[str, ...]:
    """The file suffixes (without the dot) matplotlib can save a figure as."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted(FigureCanvasBase.get_supported_filetypes()))


def check_image_path(output: Path) -> None:
    """Refuse an output name whose suffix is not an image format matplotlib writes."""
    formats = image_formats()
    if output.suffix.lstrip(".").lower() not in formats:
        raise UsageError(f"{output}: expected an image file name ending in "
                         f"{', '.join('.' + f for f in formats)}, but got "
                         f"{output.suffix or 'no suffix'!r}")


def plot_recording(path: Path, output: Path, signals: Sequence[str], *,
                   procedure: str | None = None, t_from_s: float | None = None,
                   t_to_s: float | None = None, force: bool = False) -> Path:
    """Plot ``signals`` of the recording ``path`` to the image ``output`` (never ``path``
    itself; an existing file only with ``force``: :mod:`bench.output_files`)."""
    # imported here: the Agg backend must be selected before pyplot is first imported,
    # and only `bench plot` needs pyplot
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    check_image_path(output)
    check_new_output(output, inputs=(path,), force=force)
    with Recording.open(path) as rec:
        resolved = [resolve_signal(rec, s) for s in signals]
        start_us = None if t_from_s is None else round(t_from_s * 1e6)
        end_us = None if t_to_s is None else round(t_to_s * 1e6)
        if procedure is not None:
            p_start, p_end = procedure_span(rec, procedure)
            start_us = p_start if start_us is None else max(start_us, p_start or start_us)
            end_us = p_end if end_us is None else min(end_us, p_end or end_us)
        fig, axes = plt.subplots(len(resolved), 1, sharex=True, squeeze=False,
                                 figsize=(10, 2.4 * len(resolved) + 0.8))
        any_data = False
        for ax, (message, signal) in zip(axes[:, 0], resolved, strict=True):
            arrays = rec.signals(message, start_us=start_us, end_us=end_us)
            any_data = any_data or len(arrays) > 0
            ax.plot(arrays.drive_time_us / 1e6, arrays[signal], lw=0.8)
            unit = rec.codec.message(message).get_signal_by_name(signal).unit or ""
            ax.set_ylabel(f"{message}.{signal}" + (f" [{unit}]" if unit else ""), fontsize=8)
            ax.grid(True, alpha=0.3)
            _mark_events(ax, rec, start_us, end_us)
        if not any_data:
            plt.close(fig)
            raise RecordingError(f"no samples of {', '.join(signals)} in {path.name} "
                                 f"for the requested time span")
        axes[-1, 0].set_xlabel("drive time [s]")
        fig.suptitle(path.name + (f" - {procedure}" if procedure else ""), fontsize=10)
        fig.tight_layout()
        try:
            with replacing_output(output, inputs=(path,), force=force) as temp:
                fig.savefig(temp, dpi=110)
        except OSError as exc:
            raise RecordingError(f"cannot write {output}: {exc.strerror}") from None
        finally:
            plt.close(fig)
    return output


def _mark_events(ax: object, rec: Recording, start_us: int | None, end_us: int | None) -> None:
    for event in rec.events():
        color = _MARKED.get(event.kind)
        t = event.drive_time_us
        if color is None or t is None:
            continue
        if (start_us is not None and t < start_us) or (end_us is not None and t > end_us):
            continue
        ax.axvline(t / 1e6, color=color, lw=0.8, ls="--", alpha=0.7)  # type: ignore[attr-defined]
        if event.kind in (ev.PROCEDURE_START, ev.ABORT):
            label = procedure_name(dict(event.fields)) or event.kind
            ax.annotate(label, (t / 1e6, 1.0), xycoords=("data", "axes fraction"),  # type: ignore[attr-defined]
                        fontsize=7, rotation=90, va="top", color=color)
