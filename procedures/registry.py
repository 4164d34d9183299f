"""The registry of procedures: the Table 4 campaign's procedures, built from a spec.

    >>> from procedures.registry import get_procedure, procedure_names
    >>> procedure_names()[:2]
    ('minimum_force', 'synchronization')
    >>> get_procedure("phase_step").measurement_names()  # doctest: +SKIP

The order of :func:`procedure_names` is the campaign order of ``bench run`` (the
name -> class map is :mod:`procedures.catalog`, below the spec, which checks its
procedures against it).

Stimulus values come from a spec (the one source, :mod:`procedures.stimulus`):
:func:`procedures_from_spec` builds the procedures a given spec defines;
:func:`get_procedure` and :func:`all_procedures` default to the packaged spec.
"""

from __future__ import annotations

from collections.abc import Sequence

from procedures.catalog import CATALOG, UnknownProcedure, procedure_class, procedure_names
from procedures.procedure import (
    MeasurementDecl,
    Procedure,
    ProcedureContext,
    Progress,
)
from procedures.spec import packaged_spec
from procedures.spec_records import Spec
from procedures.stimulus import StimulusParameters, check_against_spec


def _spec_or_packaged(spec: Spec | None) -> Spec:
    return packaged_spec() if spec is None else spec


def get_procedure(name: str, parameters: StimulusParameters | None = None, *,
                  spec: Spec | None = None) -> Procedure:
    """The procedure ``name`` with the stimulus of ``spec`` (default: the packaged spec).

    ``parameters`` (a stimulus record of the procedure's type) replaces the spec's; it is
    checked against the spec like the spec's own (working band, observation covering
    the scored spans), so a run cannot be recorded that could only score ERROR.
    """
    cls = procedure_class(name)
    source = _spec_or_packaged(spec)
    proc_spec = source.procedure(name)
    if parameters is None:
        return cls(proc_spec.stimulus)
    procedure = cls(parameters)  # type check first: a wrong record is a TypeError
    check_against_spec(procedure.parameters, proc_spec, source.band_hz)
    return procedure


def procedures_from_spec(spec: Spec, names: Sequence[str] = ()) -> tuple[Procedure, ...]:
    """Procedures with the stimulus ``spec`` defines.

    No ``names``: every registered procedure the spec defines, in campaign order.
    With ``names``: those procedures, in the order given (an unregistered name raises
    :class:`UnknownProcedure` listing the valid names; a registered one the spec does
    not define raises :class:`procedures.errors.SpecError`).
    """
    if not names:
        return tuple(cls(spec.procedure(n).stimulus) for n, cls in CATALOG.items()
                     if spec.has_procedure(n))
    classes = [procedure_class(n) for n in names]  # all names checked before any is built
    return tuple(cls(spec.procedure(cls.name).stimulus) for cls in classes)


def all_procedures(spec: Spec | None = None) -> tuple[Procedure, ...]:
    """Every procedure ``spec`` (default: the packaged spec) defines, in campaign order."""
    return procedures_from_spec(_spec_or_packaged(spec))


__all__ = [
    "MeasurementDecl",
    "Procedure",
    "ProcedureContext",
    "Progress",
    "UnknownProcedure",
    "all_procedures",
    "get_procedure",
    "procedure_class",
    "procedure_names",
    "procedures_from_spec",
]
