"""Helpers for tests that build the 3R loader as a MuJoCo chain (the independent engine)."""

from __future__ import annotations

from typing import Any

import numpy as np

from loadtwin.dynamics import LoaderParameters
from loadtwin.machine import Machine


def loader_xml(template: str, machine: Machine, g: float, **extra: Any) -> str:
    """An MJCF ``template`` filled with the machine's loader: ``g``, ``a2``, ``a3``, the arm's
    and the implement's masses (``ma``, ``mi``), inertias (``ia``, ``ii``) and COGs (``ax``,
    ``az``, ``ix``, ``iz``), the payload point (``px``, ``pz``), and ``extra``; a template
    leaves out what it does not use."""
    p = LoaderParameters.from_machine(machine)
    px, pz = (float(v) for v in machine.spec.loader.implement.payload_point)
    return template.format(
        g=g,
        a2=machine.a2,
        a3=p.a3,
        ma=p.m_arm,
        ia=p.i_arm,
        mi=p.m_imp,
        ii=p.i_imp,
        ax=p.r3 * np.cos(p.alpha3),
        az=p.r3 * np.sin(p.alpha3),
        ix=p.r4 * np.cos(p.alpha4),
        iz=p.r4 * np.sin(p.alpha4),
        px=px,
        pz=pz,
        **extra,
    )
