"""The one model-compatibility rule (ppnn.nn.compatibility) and the study's model pairing."""

from __future__ import annotations

import numpy as np

from ppnn.nn.compatibility import ENERGY_RTOL, Z_ATOL_MM, Mismatch, energy_matches, model_mismatches
from ppnn.nn.shipped import select_dataset_model

Z = np.linspace(0.0, 200.0, 201)


def test_mismatches_in_order_with_values():
    assert model_mismatches(model_energy_MeV=200.0, model_z_mm=Z, energy_MeV=200.0 * (1 + ENERGY_RTOL / 2),
                            z_mm=Z + Z_ATOL_MM / 2, thickness_mm=200.0) == []
    got = model_mismatches(model_energy_MeV=200.0, model_z_mm=Z, energy_MeV=230.0, z_mm=Z + 0.5, thickness_mm=230.0)
    assert got == [Mismatch("energy", 200.0, 230.0), Mismatch("thickness", 200.0, 230.0),
                   Mismatch("plane_depths", 200.0, 200.5, 0.5)]
    assert model_mismatches(model_energy_MeV=None, model_z_mm=Z, z_mm=Z[:101]) == [Mismatch("plane_count", 201, 101)]
    assert energy_matches(200.0, 200.1) and not energy_matches(200.0, 200.3)


def test_study_pairing_takes_the_full_physics_model_for_the_em_set():
    assert select_dataset_model("water200_em", pairing="study").name == "ppnn-water200-full"
    assert select_dataset_model("water200_em", pairing="matched").name == "ppnn-water200-em"
    assert select_dataset_model("slab230_full").name == "ppnn-water230-full"  # the water fallback
