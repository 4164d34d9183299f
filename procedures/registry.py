"""The registry of procedures: a name -> implementation map of the Table 4 campaign.

    >>> from procedures.registry import get_procedure, procedure_names
    >>> procedure_names()[:2]
    ('minimum_force', 'synchronization')
    >>> get_procedure("phase_step").measurement_names()  # doctest: +SKIP

The order of :func:`procedure_names` is the campaign order of ``bench run``:
the minimum-force and synchronization procedures at dtheta = pi first (paper
Fig. 11; both hold 0 N, so the second starts where the first ends), then the
three steps in the paper's order (Fig. 12, 13, 14), then the sweep across the
working band.
"""

from __future__ import annotations

from typing import Any

from procedures.errors import ProcedureError
from procedures.procedure import (
    MeasurementDecl,
    Procedure,
    ProcedureContext,
    Progress,
)


class UnknownProcedure(ProcedureError, KeyError):
    """A procedure name that is not in the registry; the message lists the valid ones."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


def _catalog() -> dict[str, type[Procedure]]:
    # Imported here so the procedure modules can import this package's base classes.
    from procedures.steady_procedures import (
        FrequencyAccuracy,
        MinimumForce,
        Synchronization,
    )
    from procedures.step_procedures import AmplitudeStep, FrequencyStep, PhaseStep

    ordered: tuple[type[Procedure], ...] = (MinimumForce, Synchronization, AmplitudeStep,
                                             FrequencyStep, PhaseStep, FrequencyAccuracy)
    return {cls.name: cls for cls in ordered}


def procedure_names() -> tuple[str, ...]:
    """Names of every registered procedure, in campaign order."""
    return tuple(_catalog())


def procedure_class(name: str) -> type[Procedure]:
    catalog = _catalog()
    try:
        return catalog[name]
    except KeyError:
        valid = ", ".join(catalog)
        raise UnknownProcedure(
            f"expected a procedure name ({valid}), but got {name!r}"
        ) from None


def get_procedure(name: str, parameters: Any | None = None) -> Procedure:
    """An instance of the procedure ``name`` (default stimulus parameters if None)."""
    return procedure_class(name)(parameters)


def all_procedures() -> tuple[Procedure, ...]:
    """One instance of every procedure with default parameters, in campaign order."""
    return tuple(cls() for cls in _catalog().values())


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
]
