"""The catalog of procedure implementations: name -> class, in campaign order.

The order of :func:`procedure_names` is the campaign order of ``bench run``:
the minimum-force and synchronization procedures at dtheta = pi first (paper
Fig. 11; both hold 0 N, so the second starts where the first ends), then the
three steps in the paper's order (Fig. 12, 13, 14), then the sweep across the
working band.

This module knows the classes only, not the spec: the spec (:mod:`procedures.spec`)
checks each of its procedures against the class of its name here, and the registry
(:mod:`procedures.registry`) builds procedures from a spec. Layers, bottom up:
procedure base classes -> procedure modules -> catalog -> spec -> registry.
"""

from __future__ import annotations

from types import MappingProxyType

from procedures.errors import ProcedureError
from procedures.procedure import Procedure
from procedures.steady_procedures import FrequencyAccuracy, MinimumForce, Synchronization
from procedures.step_procedures import AmplitudeStep, FrequencyStep, PhaseStep


class UnknownProcedure(ProcedureError, KeyError):
    """A procedure name that is not in the registry; the message lists the valid ones."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


_ORDERED: tuple[type[Procedure], ...] = (MinimumForce, Synchronization, AmplitudeStep,
                                         FrequencyStep, PhaseStep, FrequencyAccuracy)
CATALOG = MappingProxyType({cls.name: cls for cls in _ORDERED})


def procedure_names() -> tuple[str, ...]:
    """Names of every registered procedure, in campaign order."""
    return tuple(CATALOG)


def procedure_class(name: str) -> type[Procedure]:
    """The class of procedure ``name``; else :class:`UnknownProcedure` listing the names."""
    try:
        return CATALOG[name]
    except KeyError:
        valid = ", ".join(CATALOG)
        raise UnknownProcedure(
            f"expected a procedure name ({valid}), but got {name!r}"
        ) from None


__all__ = ["CATALOG", "UnknownProcedure", "procedure_class", "procedure_names"]
