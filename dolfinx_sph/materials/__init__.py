"""Constitutive library: equations of state, strength, failure and the point update.

The numba kernels work on plain arrays (see docs/architecture.md, "The material-point
contract"); the classes only hold and validate constants and pack them into a
:class:`MaterialTable`.
"""

from .eos import (SOUND_SPEED_MIN, IdealGasEOS, JWLEOS, LinearEOS, MieGruneisenEOS,
                  eos_pressure_sound_speed, eos_update)
from .failure import JohnsonCookDamage
from .kernel import update_point, update_points, update_points_serial
from .layout import (EOS_IDEAL_GAS, EOS_JWL, EOS_LINEAR, EOS_MIE_GRUNEISEN,
                     FAILURE_JOHNSON_COOK, FAILURE_NONE, KIND_EOS, KIND_FAILURE,
                     KIND_STRENGTH, NPARAM, STRENGTH_ELASTIC, STRENGTH_J2,
                     STRENGTH_JOHNSON_COOK, STRENGTH_NONE)
from .driver import drive
from .library import (al2024_t4, al6061_t6, comp_b, elastic, elastic_aluminium,
                      elastic_steel, hmx_jo9159_proxy, ofhc_copper, stainless_304_hr2_proxy,
                      steel_4340, tnt)
from .material import Material, MaterialTable, longitudinal_wave_speed, shear_modulus
from .state import MaterialState
from .strength import J2, Elastic, JohnsonCook

__all__ = [
    "EOS_IDEAL_GAS", "EOS_JWL", "EOS_LINEAR", "EOS_MIE_GRUNEISEN", "FAILURE_JOHNSON_COOK",
    "FAILURE_NONE", "KIND_EOS", "KIND_FAILURE", "KIND_STRENGTH", "NPARAM",
    "SOUND_SPEED_MIN", "STRENGTH_ELASTIC", "STRENGTH_J2", "STRENGTH_JOHNSON_COOK",
    "STRENGTH_NONE",
    "Elastic", "IdealGasEOS", "J2", "JWLEOS", "JohnsonCook", "JohnsonCookDamage",
    "LinearEOS", "Material", "MaterialState", "MaterialTable", "MieGruneisenEOS",
    "al2024_t4", "al6061_t6", "comp_b", "drive", "elastic", "elastic_aluminium",
    "elastic_steel",
    "eos_pressure_sound_speed", "eos_update", "hmx_jo9159_proxy", "longitudinal_wave_speed",
    "ofhc_copper", "shear_modulus", "stainless_304_hr2_proxy", "steel_4340", "tnt",
    "update_point", "update_points", "update_points_serial",
]
