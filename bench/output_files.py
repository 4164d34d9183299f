"""Creating the bench's output files without ever losing or overwriting evidence.

Every command that writes goes through this module (DESIGN.md, Recording: "files are
created exclusively, no command writes over one of its inputs"):

- :func:`create_new_file` claims a new file exclusively (``O_CREAT | O_EXCL``): when the
  name is taken -- by an earlier run, or by a run started at the same moment into the
  same directory -- it takes the next one (``name-1.ext``, ``name-2.ext``, ...). Two
  processes can never get the same file, which an ``exists()`` check followed by an
  ``open("wb")`` cannot promise.
- :func:`replacing_output` is for files the user names (``-o``): it refuses a path that
  is, or links to, one of the command's inputs (compared by device and inode, so hard
  links and symbolic links count), refuses an existing file unless ``--force``
  (:data:`force_option`) was given, and writes into a temporary file beside the target
  that is renamed onto it only once it is complete, so a failed or interrupted write
  leaves the old file (or nothing) rather than a half-written one.
- :func:`check_not_an_input` is the input check alone (for directories of outputs).

Errors are :class:`OutputRefused` (a usage error: exit 2, one line naming the path).
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, TypeVar

import click

from bench.errors import UsageError

MAX_NAME_TRIES = 10_000  # next names tried before giving up on a directory
# a file name of at most this many bytes fits every common file system (ext4, NTFS, APFS:
# 255); callers shorten what they build from user text (a DUT serial) to stay below it
MAX_NAME_BYTES = 255
_TEMP_MARK = ".partial"
_NEW_FILE_FLAGS = os.O_CREAT | os.O_EXCL | os.O_WRONLY | getattr(os, "O_BINARY", 0)
_F = TypeVar("_F", bound=Callable[..., Any])


class OutputRefused(UsageError):
    """An output path the bench will not write: an input, an existing file, a bad name."""


def force_option(function: _F) -> _F:
    """The shared ``--force`` option of every command that writes files the user names."""
    decorated: _F = click.option(
        "--force", is_flag=True, default=False,
        help="Replace an existing output file (never one of the inputs).")(function)
    return decorated


def _identity(path: Path) -> tuple[int, int] | None:
    """(device, inode) of the file ``path`` names (following links), None if there is none."""
    try:
        info = path.stat()
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OutputRefused(f"{path}: expected a file or a new path, but it is a loop of "
                                "symbolic links") from None
        if exc.errno == errno.ENAMETOOLONG:
            raise OutputRefused(f"{path}: expected a file name of at most {MAX_NAME_BYTES} "
                                "bytes, but it is longer") from None
        raise
    return info.st_dev, info.st_ino


def check_not_an_input(output: str | Path, inputs: Iterable[str | Path]) -> None:
    """Refuse ``output`` if it is, or links to, one of ``inputs`` (same device and inode)."""
    target = Path(output)
    mine = _identity(target)
    if mine is None:
        return
    for item in inputs:
        source = Path(item)
        if _identity(source) == mine:
            what = "" if source == target else f" {source}"
            raise OutputRefused(f"{target}: expected an output path other than the input, "
                                f"but it is the same file as the input{what}")


def check_new_output(output: str | Path, *, inputs: Iterable[str | Path] = (),
                     force: bool = False) -> Path:
    """``output`` as a path the caller may write: not an input, not a directory, new
    unless ``force``; returns it."""
    target = Path(output)
    check_not_an_input(target, inputs)
    if target.is_dir():
        raise OutputRefused(f"{target}: expected a file to write, but it is a directory")
    if len(os.fsencode(target.name)) > MAX_NAME_BYTES:
        raise OutputRefused(f"{target.name[:40]}...: expected a file name of at most "
                            f"{MAX_NAME_BYTES} bytes, but it has {len(os.fsencode(target.name))}")
    if not force and (target.exists() or target.is_symlink()):
        raise OutputRefused(f"{target}: expected a new file, but it exists (--force replaces "
                            "it)")
    return target


def numbered_name(stem: str, suffix: str, number: int) -> str:
    """``stem + suffix`` for 0, else ``stem-<number> + suffix``."""
    return f"{stem}{suffix}" if number == 0 else f"{stem}-{number}{suffix}"


def create_new_file(directory: str | Path, stem: str, suffix: str) -> tuple[Path, BinaryIO]:
    """Create ``directory/stem+suffix`` exclusively, or the first free ``stem-N+suffix``;
    returns the path and the file, open for binary writing (the caller closes it).

    Exclusive creation is atomic in the file system: of several processes trying one
    name, exactly one gets it and the others go on to the next name.
    """
    folder = Path(directory)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputRefused(f"{folder}: expected a directory to write into, but it cannot "
                            f"be created ({exc.strerror})") from None
    for number in range(MAX_NAME_TRIES):
        path = folder / numbered_name(stem, suffix, number)
        try:
            fd = os.open(path, _NEW_FILE_FLAGS, 0o666)
        except FileExistsError:
            continue
        except IsADirectoryError:
            continue
        except OSError as exc:
            if exc.errno == errno.ENAMETOOLONG:
                raise OutputRefused(f"{path.name[:40]}...: expected a file name of at most "
                                    f"{MAX_NAME_BYTES} bytes, but it is longer") from None
            raise
        return path, os.fdopen(fd, "wb")
    raise OutputRefused(f"{folder}: expected a free name {stem}-N{suffix}, but "
                        f"{MAX_NAME_TRIES} are taken")


def claim_new_file(directory: str | Path, stem: str, suffix: str) -> Path:
    """:func:`create_new_file`, closed at once: the empty file is the caller's to fill."""
    path, handle = create_new_file(directory, stem, suffix)
    handle.close()
    return path


def _temp_beside(target: Path) -> Path:
    """A new, exclusively created empty file in ``target``'s directory (same suffix, so
    writers that choose the format by the name still do)."""
    for _ in range(100):
        temp = target.with_name(f".{target.stem}.{secrets.token_hex(4)}{_TEMP_MARK}"
                                f"{target.suffix}")
        try:
            os.close(os.open(temp, _NEW_FILE_FLAGS, 0o666))
        except FileExistsError:
            continue
        return temp
    raise OutputRefused(f"{target.parent}: cannot create a temporary file beside {target.name}")


def _publish(temp: Path, target: Path, force: bool) -> None:
    """Move the finished ``temp`` onto ``target``; without ``force`` never over a file that
    appeared meanwhile (a hard link is created exclusively, then the temporary removed)."""
    if force:
        os.replace(temp, target)
        return
    try:
        os.link(temp, target)
    except FileExistsError:
        raise OutputRefused(f"{target}: expected a new file, but it was created while this "
                            "command wrote it (--force replaces it)") from None
    except OSError:  # a file system without hard links: the check, then the rename
        if target.exists() or target.is_symlink():
            raise OutputRefused(f"{target}: expected a new file, but it exists (--force "
                                "replaces it)") from None
        os.replace(temp, target)
        return
    temp.unlink()


@contextlib.contextmanager
def replacing_output(output: str | Path, *, inputs: Iterable[str | Path] = (),
                     force: bool = False) -> Iterator[Path]:
    """Write ``output`` through a temporary file: yields the temporary path to write;
    when the block ends without an error it becomes ``output``, otherwise it is removed.

    Refuses (:class:`OutputRefused`) an ``output`` that is one of ``inputs`` or links to
    one, a directory, and an existing file unless ``force``.
    """
    inputs = tuple(inputs)
    target = check_new_output(output, inputs=inputs, force=force)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputRefused(f"{target.parent}: expected a directory to write into, but it "
                            f"cannot be created ({exc.strerror})") from None
    temp = _temp_beside(target)
    try:
        yield temp
        check_not_an_input(target, inputs)  # a link made to an input while we wrote
        _publish(temp, target, force)
    finally:
        with contextlib.suppress(FileNotFoundError):
            temp.unlink()


@dataclass(frozen=True)
class OutputPolicy:
    """How a command may write a file: the inputs it must never write over, whether an
    existing file is replaced (``--force``), or whether a taken name is left alone and
    the next free one (``name-1.ext`` ...) used instead (``bench run``'s reports, named
    after a recording that was itself created exclusively)."""

    inputs: tuple[Path, ...] = ()
    force: bool = False
    next_free_name: bool = False


NEW_FILES_ONLY = OutputPolicy()  # the default: no inputs known, never over an existing file


def write_output(output: str | Path, data: bytes | str,
                 policy: OutputPolicy = NEW_FILES_ONLY) -> Path:
    """Write ``data`` (text as UTF-8) to ``output`` by ``policy`` through a temporary file
    renamed into place when complete; returns the path written (with
    ``next_free_name`` possibly ``output`` numbered)."""
    payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    if not policy.next_free_name:
        with replacing_output(output, inputs=policy.inputs, force=policy.force) as temp:
            temp.write_bytes(payload)
        return Path(output)
    target = check_new_output(output, inputs=policy.inputs, force=True)
    target.parent.mkdir(parents=True, exist_ok=True)
    stem, suffix = _split_report_suffix(target.name)
    temp = _temp_beside(target)
    try:
        temp.write_bytes(payload)
        for number in range(MAX_NAME_TRIES):
            path = target.with_name(numbered_name(stem, suffix, number))
            try:
                os.link(temp, path)
            except FileExistsError:
                continue
            return path
        raise OutputRefused(f"{target.parent}: expected a free name {stem}-N{suffix}, but "
                            f"{MAX_NAME_TRIES} are taken")
    finally:
        with contextlib.suppress(FileNotFoundError):
            temp.unlink()


def _split_report_suffix(name: str) -> tuple[str, str]:
    """``("run", ".junit.xml")`` for ``run.junit.xml``: the number goes before every suffix
    of a report name (``run-1.junit.xml``, not ``run.junit-1.xml``)."""
    for suffix in (".junit.xml",):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], suffix
    path = Path(name)
    return path.stem, path.suffix


__all__ = ["MAX_NAME_BYTES", "NEW_FILES_ONLY", "OutputPolicy", "OutputRefused", "check_new_output",
           "check_not_an_input", "claim_new_file", "create_new_file", "force_option",
           "numbered_name", "replacing_output", "write_output"]
