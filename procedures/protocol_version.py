"""Which protocol version a recording speaks, and whether this scorer can read it.

Two sources say it: the DBC attached to the recording (its ``ProtocolVersion``
attribute, "major.minor") and the drive itself (Identity page 0, ProtocolMajor and
ProtocolMinor; else the ``dut`` metadata record's ``protocol_version``). Each is
compared with :data:`drivers.protocol.PROTOCOL_VERSION`, the version this scorer
implements: a different MAJOR version changes what frames mean, so the recording is
refused (:class:`procedures.errors.ProtocolVersionError`, a bad-input error: exit 2);
a different minor version only adds to the protocol, so it is scored with a warning.
"""

from __future__ import annotations

import re

import numpy as np

from drivers.codec import Codec
from drivers.protocol import PROTOCOL_VERSION
from procedures.errors import ProtocolVersionError
from procedures.recording_source import RecordingSource

Version = tuple[int, int]
_VERSION_RE = re.compile(r"^\s*(\d+)\.(\d+)\s*$")


def parse_version(text: object) -> Version | None:
    """``(major, minor)`` of ``"1.0"``, or None if ``text`` is not of that form."""
    match = _VERSION_RE.match(str(text))
    return (int(match.group(1)), int(match.group(2))) if match else None


def _text(version: Version) -> str:
    return f"{version[0]}.{version[1]}"


def dbc_protocol_version(codec: Codec) -> Version | None:
    """The ``ProtocolVersion`` attribute of ``codec``'s DBC (None if it has none)."""
    dbc = getattr(getattr(codec, "database", None), "dbc", None)
    attributes = getattr(dbc, "attributes", None) or {}
    attribute = attributes.get("ProtocolVersion")
    return None if attribute is None else parse_version(attribute.value)


def drive_protocol_version(recording: RecordingSource) -> Version | None:
    """The protocol version the drive reported: its Identity page 0 frames, else the
    ``dut`` metadata (None when the recording has neither)."""
    codec = recording.codec
    if "Identity" in codec.message_names:
        try:
            ident = recording.signals("Identity")
            major = np.asarray(ident["ProtocolMajor"], dtype=np.float64)
            minor = np.asarray(ident["ProtocolMinor"], dtype=np.float64)
        except Exception:  # a DBC whose Identity lacks these signals: try the metadata
            major = minor = np.zeros(0)
        page0 = np.isfinite(major) & np.isfinite(minor)
        if np.any(page0):
            i = int(np.flatnonzero(page0)[-1])  # the latest answer
            return int(major[i]), int(minor[i])
    meta = recording.metadata.get("dut", {})
    return parse_version(meta["protocol_version"]) if "protocol_version" in meta else None


def check_protocol_version(recording: RecordingSource, supported: Version = PROTOCOL_VERSION
                           ) -> tuple[str, ...]:
    """Refuse a recording of another major protocol version; warnings for a minor one.

    Raises :class:`ProtocolVersionError` (one line naming both versions) if the attached
    DBC or the drive says another major version than ``supported``.
    """
    name = recording.path.name or "the recording"
    sources = (("its DBC's ProtocolVersion", dbc_protocol_version(recording.codec)),
               ("the drive's Identity", drive_protocol_version(recording)))
    warnings: list[str] = []
    for label, version in sources:
        if version is None:
            continue
        if version[0] != supported[0]:
            raise ProtocolVersionError(
                f"{name}: expected protocol version {supported[0]}.x (this scorer implements "
                f"{_text(supported)}), but {label} is {_text(version)}")
        if version[1] != supported[1]:
            warnings.append(f"{name}: {label} is protocol {_text(version)}, this scorer "
                            f"implements {_text(supported)}: scored as {_text(supported)}")
    return tuple(warnings)


__all__ = ["check_protocol_version", "dbc_protocol_version", "drive_protocol_version",
           "parse_version"]
