"""Construction: one-line ValueError messages that name the fix; the named library."""

import math

import pytest

from dolfinx_sph.materials import (J2, Elastic, IdealGasEOS, JohnsonCook, JohnsonCookDamage,
                                   JWLEOS, LinearEOS, Material, MaterialState, MaterialTable,
                                   MieGruneisenEOS, al2024_t4, al6061_t6, comp_b, drive,
                                   elastic, elastic_aluminium, elastic_steel,
                                   hmx_jo9159_proxy, ofhc_copper, stainless_304_hr2_proxy,
                                   steel_4340, tnt)

LIN = LinearEOS(1e9)
JC_ARGS = dict(G=27e9, A=3e8, B=1e8, n=0.4, C=0.01, m=1.0, T_melt=900.0, T_room=293.0,
               cp=900.0)

BAD = [
    (lambda: Material("Al", -1, LIN), r"^Material 'Al': rho0 must be > 0 kg/m\^3, got -1$"),
    (lambda: Material("", 1.0, LIN), r"name must be a non-empty string"),
    (lambda: Material("Al", "heavy", LIN), r"Material 'Al': rho0 must be a number"),
    (lambda: Material("Al", math.inf, LIN), r"Material 'Al': rho0 must be finite"),
    (lambda: Material("Al", 1.0, "linear"), r"Material 'Al': eos must be one of LinearEOS"),
    (lambda: Material("Al", 1.0, LIN, strength=J2),
     r"Material 'Al': strength must be None or one of Elastic, J2, JohnsonCook"),
    (lambda: Material("Al", 1.0, LIN, Elastic(1e9), JohnsonCookDamage(0.1, 0.2, -1, 0, 0)),
     r"Material 'Al': JohnsonCookDamage needs a plastic strength \(J2 or JohnsonCook\), "
     r"got Elastic"),
    (lambda: Material("Al", 1.0, LIN, p_min=1e8), r"Material 'Al': p_min must be <= 0 Pa"),
    (lambda: Material("Cu", 1.0, LIN, proxy=True),
     r"Material 'Cu': a proxy material must say 'proxy'"),
    (lambda: LinearEOS(-1), r"^LinearEOS: K must be > 0 Pa, got -1$"),
    (lambda: MieGruneisenEOS(0.0, 1.4, 2.0), r"MieGruneisenEOS: c0 must be > 0 m/s, got 0"),
    (lambda: MieGruneisenEOS(5000.0, 1.4, -2.0), r"MieGruneisenEOS: gamma0 must be >= 0"),
    (lambda: JWLEOS(1e11, 1e9, 4.0, 1.0, 0.3, -7e9, 7000.0, 2e10),
     r"JWLEOS: e0 must be > 0 J/m\^3, got -7e\+09"),
    (lambda: IdealGasEOS(1.0), r"IdealGasEOS: gamma must be > 1, got 1"),
    (lambda: Elastic(0.0), r"Elastic: G must be > 0 Pa, got 0"),
    (lambda: J2(27e9, -3e8), r"J2: Y0 must be > 0 Pa, got -3e\+08"),
    (lambda: J2(27e9, 3e8, -1.0), r"J2: H must be >= 0 Pa, got -1"),
    (lambda: JohnsonCook(**{**JC_ARGS, "n": 0.0}), r"JohnsonCook: n must be > 0, got 0"),
    (lambda: JohnsonCook(**{**JC_ARGS, "T_melt": 200.0}),
     r"JohnsonCook: T_melt must be > T_room = 293 K, got 200"),
    (lambda: JohnsonCook(**JC_ARGS, taylor_quinney=1.5),
     r"JohnsonCook: taylor_quinney must be in \[0, 1\], got 1.5"),
    (lambda: JohnsonCookDamage(-0.3, 0.1, -1.0, 0.0, 0.0),
     r"JohnsonCookDamage: D1 \+ D2 \(failure strain at zero triaxiality\) must be > 0"),
    (lambda: JohnsonCookDamage(0.1, 0.2, -1.0, 0.0, 0.0, epsdot0=0.0),
     r"JohnsonCookDamage: epsdot0 must be > 0 1/s, got 0"),
    (lambda: MaterialTable([]), r"MaterialTable: give at least one Material"),
    (lambda: MaterialTable([tnt(), tnt()]),
     r"MaterialTable: material names must be unique, repeated: TNT"),
    (lambda: MaterialTable([LIN]), r"MaterialTable: every entry must be a Material"),
    (lambda: MaterialTable([tnt()]).index("RDX"), r"no material named 'RDX'; have TNT"),
    (lambda: MaterialState.create(MaterialTable([tnt()]), [0, 1]),
     r"MaterialState.create: material id 1 is outside the table of 1 materials"),
    (lambda: elastic(2700.0, 70e9, 0.5), r"elastic 'elastic': nu must be in \(-1, 0.5\), got 0.5"),
    (lambda: drive(MaterialTable([tnt()]), None, None, 1.0, 1, record=("stress",)),
     r"drive: cannot record stress"),
]


@pytest.mark.parametrize("make, message", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_input_one_line_message(make, message):
    with pytest.raises(ValueError, match=message) as info:
        make()
    assert "\n" not in str(info.value)


def test_jc_defaults():
    jc = JohnsonCook(**JC_ARGS)
    assert jc.epsdot0 == 1.0 and jc.taylor_quinney == 0.9


LIBRARY = [al6061_t6, al2024_t4, ofhc_copper, steel_4340, stainless_304_hr2_proxy, tnt,
           comp_b, hmx_jo9159_proxy, elastic_aluminium, elastic_steel]


@pytest.mark.parametrize("factory", LIBRARY, ids=[f.__name__ for f in LIBRARY])
def test_library_materials_have_sources(factory):
    mat = factory()
    assert mat.source
    assert mat.proxy == ("proxy" in factory.__name__)
    if mat.proxy:
        assert "proxy" in mat.name.lower()
    MaterialTable([mat])  # packs


def test_library_constants():
    al = elastic_aluminium()
    assert al.eos.K == pytest.approx(70e9 / (3 * (1 - 0.66)))
    assert al.G == pytest.approx(70e9 / 2.66)
    assert elastic_steel().rho0 == 7830.0
    a = al6061_t6()
    assert (a.rho0, a.eos.c0, a.eos.s, a.eos.gamma0, a.G) == (2703.0, 5240.0, 1.40, 1.97,
                                                              27.6e9)
    assert (a.strength.A, a.strength.B, a.strength.n, a.strength.T_melt) == (324e6, 114e6,
                                                                             0.42, 925.0)
    cu = ofhc_copper().strength
    assert (cu.A, cu.B, cu.n, cu.C, cu.m, cu.cp, cu.T_melt) == (90e6, 292e6, 0.31, 0.025,
                                                                1.09, 383.0, 1356.0)
    st = steel_4340()
    assert (st.failure.D1, st.failure.D2, st.failure.D3, st.failure.D4, st.failure.D5) == (
        0.05, 3.44, -2.12, 0.002, 0.61)
    assert "borrowed" in st.description
    h = hmx_jo9159_proxy()
    assert h.eos.D_cj == 9110.0 and h.eos.p_cj == 42e9 and "JO-9159" in h.name
    assert "HR2" in stainless_304_hr2_proxy().name
