"""Packed parameter layout and kind codes shared by every material kernel.

A :class:`~dolfinx_sph.materials.material.MaterialTable` packs each material into one row
of ``params`` (float64, ``NPARAM`` columns) and one row of ``kinds`` (int64, 3 columns).
Kernels read the row of a point's material with the named indices below, never with
literal numbers. Each model owns a block of columns; the meaning of a column inside a
block depends on the kind.
"""

# --- columns of ``kinds`` -------------------------------------------------------------
KIND_EOS = 0
KIND_STRENGTH = 1
KIND_FAILURE = 2
NKIND = 3

# --- equation-of-state kinds -----------------------------------------------------------
EOS_LINEAR = 0
EOS_MIE_GRUNEISEN = 1
EOS_JWL = 2
EOS_IDEAL_GAS = 3

# --- strength kinds --------------------------------------------------------------------
STRENGTH_NONE = 0
STRENGTH_ELASTIC = 1
STRENGTH_J2 = 2
STRENGTH_JOHNSON_COOK = 3

# --- failure kinds ---------------------------------------------------------------------
FAILURE_NONE = 0
FAILURE_JOHNSON_COOK = 1

# --- columns of ``params``: common -----------------------------------------------------
P_RHO0 = 0  # reference density, kg/m^3
P_PMIN = 1  # pressure cutoff (most tensile pressure allowed), Pa; -inf for none
P_G = 2  # shear modulus, Pa (0 for fluids)

# --- EOS block -------------------------------------------------------------------------
P_EOS = 3
LIN_K = P_EOS  # bulk modulus, Pa
MG_C0 = P_EOS  # bulk sound speed of the Us-up fit, m/s
MG_S = P_EOS + 1  # slope of the Us-up fit
MG_GAMMA0 = P_EOS + 2  # reference Grueneisen coefficient
JWL_A = P_EOS  # Pa
JWL_B = P_EOS + 1  # Pa
JWL_R1 = P_EOS + 2
JWL_R2 = P_EOS + 3
JWL_OMEGA = P_EOS + 4
IG_GAMMA = P_EOS  # ratio of specific heats
N_EOS = 5

# --- strength block --------------------------------------------------------------------
P_STRENGTH = P_EOS + N_EOS
J2_Y0 = P_STRENGTH  # initial yield stress, Pa
J2_H = P_STRENGTH + 1  # linear hardening modulus d sigma_y / d eps_p, Pa
JC_A = P_STRENGTH  # Pa
JC_B = P_STRENGTH + 1  # Pa
JC_N = P_STRENGTH + 2
JC_C = P_STRENGTH + 3
JC_M = P_STRENGTH + 4
JC_TMELT = P_STRENGTH + 5  # K
JC_TROOM = P_STRENGTH + 6  # K
JC_CP = P_STRENGTH + 7  # specific heat, J/(kg K)
JC_EPSDOT0 = P_STRENGTH + 8  # reference plastic strain rate, 1/s
JC_CHI = P_STRENGTH + 9  # Taylor-Quinney coefficient
N_STRENGTH = 10

# --- failure block ---------------------------------------------------------------------
P_FAILURE = P_STRENGTH + N_STRENGTH
JCD_D1 = P_FAILURE
JCD_D2 = P_FAILURE + 1
JCD_D3 = P_FAILURE + 2
JCD_D4 = P_FAILURE + 3
JCD_D5 = P_FAILURE + 4
JCD_EPSDOT0 = P_FAILURE + 5  # reference plastic strain rate of the D4 term, 1/s
N_FAILURE = 6

NPARAM = P_FAILURE + N_FAILURE
