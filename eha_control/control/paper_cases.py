"""The paper's cases (Section IV) and the PI baseline (Section V) as parameter sets, and a loop-rate change."""
from __future__ import annotations

import copy
from typing import Any

CASES = ("1", "2", "3", "4", "pi")
CASE_TITLES = {
    "1": "Case 1: controller (37), no disturbance",
    "2": "Case 2: controller (37), with disturbance",
    "3": "Case 3: controller (27)-(28) with the Friedland estimator (36)",
    "4": "Case 4: proposed DOB method (8)-(9), (27)-(29)",
    "pi": "PI + velocity feed-forward baseline",
}


def case_params(case: str, params: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The parameter set of one case (Section IV), derived from a base parameter set."""
    if case not in CASES:
        raise ValueError(f"unknown case '{case}' (one of {', '.join(CASES)})")
    p = copy.deepcopy(params)
    plant, dob, ctl = p["plant_node"], p["dob_node"], p["controller_node"]
    plant["disturbance_enabled"] = case != "1"
    dob["estimator"] = "friedland" if case == "3" else "dob"
    ctl["law"] = {"1": "nocomp", "2": "nocomp", "3": "comp", "4": "comp", "pi": "pi"}[case]
    return p


def set_rate(params: dict[str, dict[str, Any]], rate_hz: float) -> dict[str, dict[str, Any]]:
    """Same parameters at another loop rate (plant substeps scaled to keep the RK4 step)."""
    p = copy.deepcopy(params)
    base = float(p["plant_node"]["rate_hz"])
    sub = int(p["plant_node"]["substeps"])
    for node in p.values():
        if "rate_hz" in node:
            node["rate_hz"] = float(rate_hz)
    p["plant_node"]["substeps"] = max(1, round(sub * base / rate_hz))
    return p
