"""The impact law of a reproduction cell: ours (the scenario's SimConfig) or the standard
Moreau–Jean Newton law on the whole index set, ``sim.config.SimConfig.standard_newton``
(restitution on every contact of the index set, no threshold, no hold band, no gap-drift
correction: what Siconos' ``MoreauJeanOSI`` + ``NewtonImpactNSL`` apply).

Until ``SimConfig.standard_newton`` exists (it is being added in ``sim/``), a cell asking for
it falls back to our law with a :class:`RuntimeWarning`, and :func:`standard_newton_available`
says so: a report must label such rows as a fallback, never as the standard law.
"""

from __future__ import annotations

import dataclasses
import warnings

from sim.config import SimConfig

IMPACT_LAWS = ("ours", "standard_newton")


def standard_newton_available() -> bool:
    """Whether ``sim.config.SimConfig.standard_newton`` exists in this checkout."""
    return callable(getattr(SimConfig, "standard_newton", None))


def sim_config_for(impact_law: str, base: SimConfig) -> SimConfig:
    """The SimConfig of a cell: ``base`` for ``"ours"``; for ``"standard_newton"``,
    ``SimConfig.standard_newton(h=base.h)`` (``base``, with a warning, if it does not
    exist yet)."""
    if impact_law == "ours":
        return base
    if impact_law != "standard_newton":
        raise ValueError(f"impact_law must be one of {IMPACT_LAWS}, got {impact_law!r}.")
    if not standard_newton_available():
        warnings.warn("sim.config.SimConfig.standard_newton does not exist yet: the "
                      "'standard_newton' cells run OUR impact law (fallback); their rows are "
                      "labelled as such.", RuntimeWarning, stacklevel=2)
        return base
    cfg = SimConfig.standard_newton(h=base.h)
    if cfg.moreau_theta != base.moreau_theta:
        cfg = dataclasses.replace(cfg, moreau_theta=base.moreau_theta)
    return cfg


__all__ = ["IMPACT_LAWS", "sim_config_for", "standard_newton_available"]
