"""Named materials with the source of every constant.

Sources are those collected in the project's reference notes (shared/reference/materials.md):

- [Steinberg] D. J. Steinberg, "Equation of state and strength properties of selected
  materials", UCRL-MA-106439 Change 1 (1996), as stored in the Uintah input library.
- [JC83] G. R. Johnson, W. H. Cook, 7th Int. Symp. Ballistics (1983) 541-547; values via
  the Uintah input library where marked.
- [JC85] G. R. Johnson, W. H. Cook, Eng. Fract. Mech. 21 (1985) 31-48 (damage constants).
- [Dobratz] B. M. Dobratz, P. C. Crawford, LLNL Explosives Handbook, UCRL-52997 Rev. 2
  (1985).
- [Spheral] LLNL Spheral expanding-tube test input (304 stainless, Steinberg-Guinan).
- [U] commonly quoted, not confirmed in a source we hold; marked wherever used.

Every function returns a new Material; units SI.
"""

from . import _checks
from ..constants import ROOM_TEMPERATURE
from .eos import JWLEOS, LinearEOS, MieGruneisenEOS
from .failure import JohnsonCookDamage
from .material import Material
from .strength import J2, Elastic, JohnsonCook

GPA = 1.0e9
MPA = 1.0e6


def elastic(rho0, E, nu, *, name="elastic", source=""):
    """Linear-EOS hypoelastic material from Young's modulus and Poisson's ratio.

    ``K = E / (3 (1 - 2 nu))`` for the linear EOS, ``G = E / (2 (1 + nu))``.

    Args:
        rho0: density, kg/m^3.
        E: Young's modulus, Pa.
        nu: Poisson's ratio, in (-1, 0.5).
        name: material name.
        source: where the constants come from.
    """
    owner = f"elastic {name!r}"
    E = _checks.positive(owner, "E", E, "Pa")
    nu = _checks.number(owner, "nu", nu)
    if not -1.0 < nu < 0.5:
        raise ValueError(f"{owner}: nu must be in (-1, 0.5), got {nu:g}")
    return Material(name, rho0, LinearEOS(E / (3.0 * (1.0 - 2.0 * nu))),
                    Elastic(E / (2.0 * (1.0 + nu))), source=source,
                    description=f"elastic, E = {E:g} Pa, nu = {nu:g}")


def elastic_aluminium():
    """Elastic aluminium: E 70 GPa, nu 0.33, rho 2700 (Hertz example, verification.md)."""
    return elastic(2700.0, 70.0 * GPA, 0.33, name="elastic aluminium",
                   source="verification.md section 2 (Hertz impact example)")


def elastic_steel():
    """Elastic steel: E 200 GPa, nu 0.3, rho 7830 (materials.md, verification constants)."""
    return elastic(7830.0, 200.0 * GPA, 0.3, name="elastic steel",
                   source="materials.md, elastic constants used in verification")


def al6061_t6():
    """Al 6061-T6: Mie-Grueneisen and G from [Steinberg], Johnson-Cook flow stress."""
    rho0 = 2703.0  # [Steinberg]
    return Material(
        "Al 6061-T6", rho0,
        MieGruneisenEOS(c0=5240.0, s=1.40, gamma0=1.97),  # [Steinberg]
        JohnsonCook(G=27.6 * GPA,  # [Steinberg] G0
                    A=324.0 * MPA, B=114.0 * MPA, n=0.42, C=0.002, m=1.34,  # JC, secondary
                    T_melt=925.0,  # JC, secondary
                    T_room=ROOM_TEMPERATURE,
                    cp=896.0),  # [U] handbook value for 6061, not in our sources
        source="EOS, G: Steinberg UCRL-MA-106439 (1996); JC A, B, n, C, m, Tm: secondary "
               "source in materials.md; cp 896 J/(kg K) [U]",
        description="cp = 896 J/(kg K) is a commonly quoted value [U]")


def al2024_t4():
    """Al 2024-T4: Mie-Grueneisen, G and Y0 from [Steinberg], J2 perfect plasticity."""
    return Material(
        "Al 2024-T4", 2785.0,  # [Steinberg]
        MieGruneisenEOS(c0=5328.0, s=1.338, gamma0=2.00),  # [Steinberg]
        J2(G=28.6 * GPA, Y0=0.26 * GPA, H=0.0),  # [Steinberg] G0, Y0
        source="Steinberg UCRL-MA-106439 (1996)",
        description="no Johnson-Cook set in our sources: J2 with Steinberg's Y0 and no "
                    "hardening (Steinberg's work hardening up to Ymax 0.76 GPa is not "
                    "modelled)")


def ofhc_copper():
    """OFHC copper: Mie-Grueneisen and G from [Steinberg], Johnson-Cook from [JC83]."""
    return Material(
        "OFHC copper", 8930.0,  # [Steinberg]; JC83 quotes 8960
        MieGruneisenEOS(c0=3940.0, s=1.489, gamma0=2.02),  # [Steinberg]
        JohnsonCook(G=47.7 * GPA,  # [Steinberg] G0 (JC83's E 124 GPa, nu 0.34 give 46.3)
                    A=90.0 * MPA, B=292.0 * MPA, n=0.31, C=0.025, m=1.09,  # [JC83]
                    T_melt=1356.0, T_room=ROOM_TEMPERATURE, cp=383.0),  # [JC83]
        source="EOS, G, rho0: Steinberg UCRL-MA-106439 (1996); JC: Johnson & Cook 1983 "
               "via Uintah",
        description="rho0 = 8930 (Steinberg, consistent with the Us-up fit) instead of "
                    "JC83's 8960")


def steel_4340():
    """4340 steel: Johnson-Cook strength [JC83] and damage [JC85]; EOS constants borrowed."""
    E, nu = 200.0 * GPA, 0.3  # materials.md elastic steel constants
    return Material(
        "4340 steel", 7830.0,  # [JC83]
        # no Us-up data for 4340 in our sources: the 304 stainless values [U]; they give
        # rho0 c0^2 = 163.5 GPa against K = E/(3(1-2nu)) = 166.7 GPa
        MieGruneisenEOS(c0=4570.0, s=1.49, gamma0=1.93),
        JohnsonCook(G=E / (2.0 * (1.0 + nu)),
                    A=792.0 * MPA, B=510.0 * MPA, n=0.26, C=0.014, m=1.03,  # [JC83]
                    T_melt=1793.0, T_room=ROOM_TEMPERATURE, cp=477.0),  # [JC83]
        JohnsonCookDamage(D1=0.05, D2=3.44, D3=-2.12, D4=0.002, D5=0.61),  # [JC85]
        source="JC strength: Johnson & Cook 1983/85; damage: Johnson & Cook 1985; "
               "G from E 200 GPa, nu 0.3; Mie-Grueneisen c0, s, Gamma0 borrowed from 304 "
               "stainless [U]",
        description="EOS constants borrowed from 304 stainless [U] (no 4340 Hugoniot data "
                    "in our sources)")


def stainless_304_hr2_proxy():
    """304 stainless as a labelled proxy for HR2 steel (no HR2 data in our sources)."""
    return Material(
        "304 stainless (proxy for HR2 steel)", 7850.0,  # [Spheral]
        MieGruneisenEOS(c0=4570.0, s=1.49, gamma0=1.93),  # [U]
        JohnsonCook(G=77.0 * GPA,  # [Spheral] Steinberg-Guinan G0
                    A=310.0 * MPA, B=1000.0 * MPA, n=0.65, C=0.07, m=1.00,  # secondary
                    T_melt=1673.0, T_room=ROOM_TEMPERATURE,  # secondary
                    cp=500.0),  # [U] handbook value for 304
        source="rho0, G: LLNL Spheral expanding-tube test (Steinberg-Guinan 304); JC: "
               "secondary source, provenance unclear; Mie-Grueneisen and cp [U]",
        proxy=True,
        description="proxy for HR2 (nitrogen-strengthened austenitic stainless), whose "
                    "constants are not in our sources; no damage constants")


def _jwl_material(name, rho0, A, B, R1, R2, omega, E0, D, p_cj, source, proxy=False,
                  description=""):
    return Material(name, rho0,
                    JWLEOS(A=A * GPA, B=B * GPA, R1=R1, R2=R2, omega=omega, e0=E0 * GPA,
                           D_cj=D, p_cj=p_cj * GPA),
                    source=source, proxy=proxy, description=description)


def tnt():
    """TNT detonation products, JWL [Dobratz]."""
    return _jwl_material("TNT", 1630.0, 373.8, 3.747, 4.15, 0.90, 0.35, 6.00, 6930.0, 21.0,
                         source="Dobratz & Crawford, UCRL-52997 Rev. 2 (1985)")


def comp_b():
    """Composition B detonation products, JWL [Dobratz]."""
    return _jwl_material("Comp B", 1717.0, 524.2, 7.678, 4.20, 1.10, 0.35, 8.50, 7980.0,
                         29.5, source="Dobratz & Crawford, UCRL-52997 Rev. 2 (1985)")


def hmx_jo9159_proxy():
    """HMX JWL as a labelled proxy for JO-9159 (no JO-9159 JWL set in our sources)."""
    return _jwl_material(
        "HMX (proxy for JO-9159)", 1891.0, 778.3, 7.071, 4.2, 1.0, 0.30, 10.5, 9110.0, 42.0,
        source="HMX set, Dobratz values via a secondary source [U]", proxy=True,
        description="JO-9159 is an HMX-based PBX (rho0 about 1860 kg/m^3, D about 8.8 km/s "
                    "[U]); the HMX set is used unchanged, including its rho0 = 1891")
