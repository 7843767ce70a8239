"""Physics of the valve flow models (thesis 3.4) built from the shipped 3sd-t profile."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from pneumo_cli import registry
from pneumo_cli.profiles.loader import load_system
from pneumo_plugins.valves.bipolynomial import BipolynomialValve
from pneumo_plugins.valves.ideal import IdealValve
from pneumo_plugins.valves.iso6358 import Iso6358Valve
from pneumo_plugins.valves.nozzle import NozzleValve
from pneumo_plugins.valves.sectional import SectionalValve

SYSTEM, _ = load_system("3sd-t")
GAS = SYSTEM.gas
PS = GAS.supply_pressure_Pa
P0 = GAS.atmospheric_pressure_Pa
VALVES = SYSTEM.valves.as_list
CHARGING = (True, False, True, False)  # V1 charges A, V2 exhausts A, V3 charges B, V4 exhausts B
DZ = 1.6
UMAX = 5.0

CLASSES = {
    "bipolynomial": BipolynomialValve,
    "sectional": SectionalValve,
    "nozzle": NozzleValve,
    "iso6358": Iso6358Valve,
    "ideal": IdealValve,
}


def build(name: str, index: int, charging: bool | None = None):
    """The model ``name`` of valve ``index`` (1–4) from the profile's block for it."""
    cls = CLASSES[name]
    valve = VALVES[index - 1]
    params = cls.Params.model_validate(valve.model_blocks.get(name, {}))
    return cls(valve, params, GAS, CHARGING[index - 1] if charging is None else charging)


# Every model the shipped profile defines: the bipolynomial, nozzle, ISO and ideal models for the
# four valves, the sectional model for valve 1 (the only one the thesis fits).
SHIPPED = [(name, i) for name in ("bipolynomial", "nozzle", "iso6358", "ideal") for i in (1, 2, 3, 4)]
SHIPPED.append(("sectional", 1))
MODELS = {f"{name}-v{i}": build(name, i) for name, i in SHIPPED}
# The sectional block of valve 1 used for an exhausting valve, to exercise the mirrored law.
MODELS["sectional-v1-as-exhaust"] = build("sectional", 1, charging=False)
REAL = {k: m for k, m in MODELS.items() if not k.startswith("ideal")}  # those with a dead zone

# The working mesh of 3.4.3: pressure 0.1–0.65 MPa, voltage dead zone–5 V.
MESH_P = [0.1e6 + 5e3 * k for k in range(111)]
MESH_U = [DZ + 0.01 * k for k in range(341)]
MESH_U[-1] = UMAX


def coefficients(index: int) -> list[float]:
    return list(VALVES[index - 1].model_blocks["bipolynomial"]["coefficients"])


def eq_349(index: int, u: float, p: float) -> float:
    """Eq. 3.4.9 term by term, straight from the profile's coefficients."""
    a, b, c, d, e, f, g, h, i = coefficients(index)
    return (
        a * u**0 * p**0 + b * u**0 * p**1 + c * u**0 * p**2
        + d * u**1 * p**0 + e * u**1 * p**1 + f * u**1 * p**2
        + g * u**2 * p**0 + h * u**2 * p**1 + i * u**2 * p**2
    )


def d_eq_349_du(index: int, u: float, p: float) -> float:
    a, b, c, d, e, f, g, h, i = coefficients(index)
    return d + e * p + f * p**2 + 2.0 * u * (g + h * p + i * p**2)


def outside(model, p: float) -> bool:
    return p >= PS if model.charging else p <= P0


# ---------------------------------------------------------------------------------------- contract


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_plugin_contract(name):
    cls = CLASSES[name]
    plugin = registry.PluginInfo("valve_models", name, f"pneumo_plugins.valves.{name}:{cls.__name__}", "pneumo", "0")
    registry.validate("valve_models", plugin, cls)  # raises on a broken contract
    assert cls.api_version == 1


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_registry_loads_the_models(name):
    assert registry.load("valve_models", name) is CLASSES[name]


@pytest.mark.parametrize("key", sorted(MODELS))
def test_results_are_python_floats(key):
    model = MODELS[key]
    assert type(model.flow(3.3, 3e5)) is float
    assert type(model.voltage_for(5e-5, 3e5)) is float


def test_ideal_needs_no_block():
    assert IdealValve.Params.model_validate({}).capacity_factor == 100.0


@pytest.mark.parametrize(
    "cls, block",
    [
        (BipolynomialValve, {"coefficients": [1.0] * 8}),
        (BipolynomialValve, {"coefficients": [1.0] * 9, "max_flow": -1e-4}),
        (BipolynomialValve, {"coefficients": [1.0] * 9, "typo": 1}),
        (SectionalValve, {"final_pressure": [3e5, -4e5], "low_area": [0, 0, 0, 1e-13], "high_area": [-1e-7, 0]}),
        (NozzleValve, {"area_max": "1 mm"}),
        (NozzleValve, {"area_max": 0.0}),
        (Iso6358Valve, {"conductance_max": 3e-10, "critical_ratio": 0.5, "laminar_ratio": 0.4}),
        (Iso6358Valve, {"conductance_max": 3e-10, "critical_ratio": 1.2}),
        (IdealValve, {"capacity_factor": 0}),
    ],
)
def test_bad_params_are_rejected(cls, block):
    with pytest.raises(ValidationError):
        cls.Params.model_validate(block)


def test_params_read_units():
    params = NozzleValve.Params.model_validate({"area_max": "0.1603 mm^2"})
    assert params.area_max_m2 == pytest.approx(1.603e-7)
    params = Iso6358Valve.Params.model_validate(
        {"conductance_max": 3.19e-10, "critical_ratio": 0.3, "reference_density": "1.185 kg/m^3"}
    )
    assert params.reference_density_kg_per_m3 == pytest.approx(1.185)
    assert params.laminar_ratio == 0.999


# --------------------------------------------------------------------------- common physical limits


@pytest.mark.parametrize("key", sorted(REAL))
def test_no_flow_at_or_below_dead_zone(key):
    model = MODELS[key]
    for p in MESH_P + [0.05e6, 0.8e6]:
        for u in (-5.0, 0.0, 0.8, 1.5, 1.599999, DZ):
            assert model.flow(u, p) == 0.0, (u, p)
    # ... but the valve does open: there is flow somewhere inside the working range.
    assert max(model.flow(UMAX, p) for p in MESH_P) > 0.0


@pytest.mark.parametrize("key", [k for k in MODELS if k.startswith("ideal")])
def test_ideal_has_no_dead_zone_and_is_linear(key):
    model = MODELS[key]
    valve = VALVES[int(key[-1]) - 1]
    k = 100.0 * valve.max_flow_kg_per_s / UMAX
    p = 0.3e6
    assert model.flow(0.0, p) == 0.0
    assert model.flow(-1.0, p) == 0.0
    assert model.flow(0.01, p) == pytest.approx(0.01 * k, rel=1e-12)
    assert model.flow(2.5, p) == pytest.approx(2.5 * k, rel=1e-12)
    assert model.flow(UMAX, p) == pytest.approx(100.0 * valve.max_flow_kg_per_s, rel=1e-12)
    assert model.voltage_for(2.5 * k, p) == pytest.approx(2.5, abs=1e-12)
    assert model.voltage_for(0.0, p) == 0.0
    assert model.voltage_for(-1e-5, p) == 0.0
    assert model.voltage_for(1e3, p) == UMAX
    assert model.voltage_for(1e-4, PS if model.charging else P0) == 0.0


@pytest.mark.parametrize("key", sorted(MODELS))
def test_no_charging_at_supply_no_exhaust_at_atmosphere(key):
    model = MODELS[key]
    dead = [PS, PS + 1.0, 0.7e6, 1e6] if model.charging else [P0, P0 - 1.0, 0.05e6, 0.0]
    for p in dead:
        for u in (0.5, 2.0, 3.0, 4.0, UMAX, 7.0):
            assert model.flow(u, p) == 0.0, (u, p)
        assert model.voltage_for(1e-4, p) == model.dead_zone
    # Just inside the limit the fully open valve passes flow.
    inside = PS - 5e3 if model.charging else P0 + 5e3
    assert model.flow(UMAX, inside) > 0.0


@pytest.mark.parametrize("key", sorted(MODELS))
@settings(max_examples=300, deadline=None)
@given(u=st.floats(-10.0, 20.0), p=st.floats(0.0, 2e6))
def test_flow_never_negative_and_capped(key, u, p):
    model = MODELS[key]
    m = model.flow(u, p)
    assert math.isfinite(m)
    assert 0.0 <= m <= model.max_flow


@pytest.mark.parametrize("key", sorted(MODELS))
@settings(max_examples=300, deadline=None)
@given(flow=st.floats(-1e-3, 2e-2), p=st.floats(0.0, 2e6))
def test_voltage_for_stays_in_range(key, flow, p):
    model = MODELS[key]
    u = model.voltage_for(flow, p)
    assert model.dead_zone <= u <= model.max_voltage
    # The voltage never gives more than the cap, and never a flow for a zero request.
    if flow <= 0.0:
        assert u == model.dead_zone
        assert model.flow(u, p) == 0.0


@pytest.mark.parametrize("key", sorted(MODELS))
def test_flow_rises_with_voltage(key):
    """Physical valves open with the voltage (the sectional fit only within each region)."""
    model = MODELS[key]
    for p in MESH_P[::5]:
        prev, prev_u = 0.0, 0.0
        for u in MESH_U:
            m = model.flow(u, p)
            if key == "sectional-v1" and prev_u <= model.breakpoint < u:
                prev = 0.0  # the sectional fit may jump down at the breakpoint (3.4.5)
            assert m >= prev * (1 - 1e-12), (u, p)
            prev, prev_u = m, u


# ------------------------------------------------------------------------------------ bipolynomial


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_bipolynomial_is_eq_349_at_full_voltage(index):
    model = MODELS[f"bipolynomial-v{index}"]
    checked = 0
    for p in MESH_P:
        m = eq_349(index, UMAX, p)
        if outside(model, p) or d_eq_349_du(index, UMAX, p) < 0 or not 0.0 < m < model.max_flow:
            continue
        assert model.flow(UMAX, p) == pytest.approx(m, rel=1e-12, abs=1e-17), p
        checked += 1
    assert checked >= 30


def test_bipolynomial_valve1_hand_value():
    # Eq. 3.4.9 with valve 1's coefficients (thesis 3.4.2.2) at 5 V, 0.3 MPa, evaluated by hand.
    terms = [
        -1.0191e-04, 5.5755e-10 * 3e5, -6.1582e-16 * 9e10,
        5.8982e-05 * 5, -5.2252e-10 * 5 * 3e5, 6.5239e-16 * 5 * 9e10,
        2.0092e-07 * 25, 1.0054e-10 * 25 * 3e5, -1.4980e-16 * 25 * 9e10,
    ]
    expected = sum(terms)
    assert expected == pytest.approx(2.366597e-4, rel=1e-6)  # summed by hand, term by term
    assert MODELS["bipolynomial-v1"].flow(5.0, 3e5) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_bipolynomial_physical_over_mesh(index):
    """Over the whole mesh the model is eq. 3.4.9 made physical, and nothing else."""
    model = MODELS[f"bipolynomial-v{index}"]
    cap = model.max_flow
    falling = 0
    for p in MESH_P:
        for u in MESH_U:
            m = model.flow(u, p)
            fit = eq_349(index, u, p)
            slope = d_eq_349_du(index, u, p)
            if u <= DZ or outside(model, p) or slope < 0.0 or fit <= 0.0:
                assert m == 0.0, (u, p)
                falling += slope < 0.0 and u > DZ and not outside(model, p) and fit > 0.0
            elif fit >= cap:
                assert m == cap, (u, p)
            else:
                assert m == pytest.approx(fit, rel=1e-12, abs=1e-17), (u, p)  # round-off of ~1e-4 terms
    if index in (2, 4):
        # docs/design.md (valve models made physical): valves 2 and 4 have a falling branch with a positive fit below ~2.3–2.7 V.
        assert falling > 100


# Where the fit reaches the cap on the mesh (the comment of the bipolynomial module).
CAPPED = {
    1: None,
    2: dict(p_min=0.5996e6, p_max=PS, u_min=4.716),
    3: dict(p_min=0.1e6, p_max=0.4373e6, u_min=4.596),
    4: dict(p_min=0.5792e6, p_max=PS, u_min=4.545),
}


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_bipolynomial_backsolve_over_mesh(index):
    """3.4.3: voltage_for(flow(u, P), P) == u wherever 0 < flow < cap (u then on the rising
    branch); it fails exactly where the flow is zero (u above the dead zone) or capped (u below
    the maximum voltage)."""
    model = MODELS[f"bipolynomial-v{index}"]
    cap = model.max_flow
    failed, zero, capped = set(), set(), set()
    inverted = 0
    for p in MESH_P:
        for u in MESH_U:
            m = model.flow(u, p)
            back = model.voltage_for(m, p)
            if abs(back - u) > 1e-6:
                failed.add((u, p))
            if m == 0.0:
                assert back == DZ
                if u > DZ:
                    zero.add((u, p))
            elif m == cap:
                assert back == UMAX
                if u < UMAX:
                    capped.add((u, p))
            else:
                assert d_eq_349_du(index, u, p) >= 0.0  # on the rising branch
                assert back == pytest.approx(u, abs=1e-6), (u, p, m)
                inverted += 1
    assert failed == zero | capped
    assert inverted > 10000
    region = CAPPED[index]
    if region is None:
        assert not capped
        assert max(eq_349(index, UMAX, p) for p in MESH_P) < cap
    else:
        assert len(capped) > 50
        assert all(region["p_min"] <= p <= region["p_max"] and u >= region["u_min"] for u, p in capped)


@pytest.mark.parametrize("index", [2, 4])
def test_bipolynomial_vertex_edge(index):
    """Just above P0 the fit at the vertex is positive: the flow jumps there from 0 to
    m(vertex); flows below m(vertex) back-solve to the vertex; just above it the root is
    ill-conditioned but still within 1e-6 V."""
    model = MODELS[f"bipolynomial-v{index}"]
    a, b, c, d, e, f, g, h, i = coefficients(index)
    seen = 0
    for k in range(1, 30):
        p = P0 + 500.0 * k
        c2, c1, c0 = g + h * p + i * p * p, d + e * p + f * p * p, a + b * p + c * p * p
        vertex = -c1 / (2 * c2)
        m_vertex = c0 - c1 * c1 / (4 * c2)
        if m_vertex <= 0 or not DZ < vertex < UMAX:
            continue
        seen += 1
        assert model.flow(vertex - 1e-6, p) == 0.0  # falling branch
        assert model.flow(vertex + 1e-9, p) == pytest.approx(m_vertex, rel=1e-6)
        assert model.voltage_for(0.5 * m_vertex, p) == pytest.approx(vertex, abs=1e-9)
        for eps in (1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2):
            u = vertex + eps
            m = model.flow(u, p)
            assert 0.0 < m < model.max_flow
            assert model.voltage_for(m, p) == pytest.approx(u, abs=1e-6)
    assert seen >= 10


def _bipoly(coeffs, max_flow=None, charging=True):
    valve = VALVES[0]
    block = {"coefficients": coeffs}
    if max_flow is not None:
        block["max_flow"] = max_flow
    return BipolynomialValve(valve, BipolynomialValve.Params.model_validate(block), GAS, charging)


def test_bipolynomial_backsolve_rules():
    model = MODELS["bipolynomial-v1"]
    p = 0.3e6
    assert model.voltage_for(0.0, p) == DZ
    assert model.voltage_for(-1e-5, p) == DZ
    assert model.voltage_for(model.max_flow, p) == UMAX
    assert model.voltage_for(1.0, p) == UMAX
    # Above what the fit reaches at this pressure but below the cap: clamped to 5 V.
    assert eq_349(1, UMAX, 0.6e6) < 1e-4 < model.max_flow
    assert model.voltage_for(1e-4, 0.6e6) == UMAX
    # The cap defaults to the valve's max_flow when the block has none.
    assert _bipoly(coefficients(1)).max_flow == VALVES[0].max_flow_kg_per_s
    assert _bipoly(coefficients(1), max_flow=1e-4).max_flow == 1e-4
    assert _bipoly(coefficients(1), max_flow=1e-4).flow(UMAX, 0.2e6) == 1e-4


def test_bipolynomial_linear_case():
    """C2 = 0 (or nearly): the fit is linear in u and the back-solve must not divide by C2."""
    linear = _bipoly([-1.6e-5, 0, 0, 1e-5, 0, 0, 0, 0, 0])  # m = 1e-5·(u − 1.6)
    assert linear.flow(3.0, 3e5) == pytest.approx(1.4e-5, rel=1e-12)
    assert linear.voltage_for(1.4e-5, 3e5) == pytest.approx(3.0, abs=1e-12)
    nearly = _bipoly([-1.6e-5, 0, 0, 1e-5, 0, 0, 1e-300, 0, 0])
    assert nearly.voltage_for(1.4e-5, 3e5) == pytest.approx(3.0, abs=1e-12)
    concave = _bipoly([-1.6e-5, 0, 0, 1e-5, 0, 0, -1e-300, 0, 0])
    assert concave.voltage_for(1.4e-5, 3e5) == pytest.approx(3.0, abs=1e-12)
    # Falling in u everywhere: no voltage gives a flow; no division by zero.
    falling = _bipoly([1e-4, 0, 0, -1e-5, 0, 0, 0, 0, 0])
    assert falling.flow(3.0, 3e5) == 0.0
    assert falling.voltage_for(1e-5, 3e5) == UMAX
    # Independent of u: the request is met or not at any voltage.
    flat = _bipoly([1e-5, 0, 0, 0, 0, 0, 0, 0, 0])
    assert flat.voltage_for(2e-5, 3e5) == UMAX
    assert flat.voltage_for(5e-6, 3e5) == DZ


def test_bipolynomial_negative_discriminant_gives_vertex():
    # m = 1e-5·(u − 3)² + 1e-6: the rising branch starts at 3 V with 1e-6 kg/s.
    model = _bipoly([9e-5 + 1e-6, 0, 0, -6e-5, 0, 0, 1e-5, 0, 0])
    assert model.flow(2.5, 3e5) == 0.0  # falling branch
    assert model.voltage_for(5e-7, 3e5) == pytest.approx(3.0, abs=1e-12)
    assert model.voltage_for(1e-5 * 1.5**2 + 1e-6, 3e5) == pytest.approx(4.5, abs=1e-12)
    # A vertex beyond the range is clamped.
    far = _bipoly([0, 0, 0, -6e-4, 0, 0, 1e-5, 0, 0])  # vertex at 30 V
    assert far.voltage_for(1e-6, 3e5) == UMAX


# --------------------------------------------------------------------------------------- sectional


def test_sectional_is_eqs_345_to_348():
    model = MODELS["sectional-v1"]

    def a11(u):
        return 1e-13 * (-0.4779 * u**3 + 3.0745 * u**2 - 4.5428 * u + 1.3312)

    def a12(u):
        return 1e-6 * (0.1645 * u - 0.4347)

    def pf(u):
        return 1e5 * (3.5714 * u - 4.7143)

    for p in (0.15e6, 0.3e6, 0.45e6):
        for u in (2.0, 2.5, 3.0):
            expected = max(a11(u), 0) * max(pf(u) - p, 0.0) ** 1.5
            assert model.flow(u, p) == pytest.approx(expected, rel=1e-9, abs=1e-20)
        for u in (3.2, 4.0, 5.0):
            expected = min(a12(u) * math.sqrt(PS - p), 2.86e-4)
            assert model.flow(u, p) == pytest.approx(expected, rel=1e-9)
    # Below its final pressure P_f(u) region 1 gives a steady state short of Ps (3.4.2.1).
    assert model.flow(2.5, pf(2.5) + 1.0) == 0.0
    assert model.flow(2.5, pf(2.5) - 1e4) > 0.0
    # Table 3.4.2: the sectional fit of valve 1 peaks at 2.86e-4 kg/s (5 V, lowest pressure).
    assert model.flow(5.0, 0.1e6) == pytest.approx(2.86e-4, rel=5e-3)


def test_sectional_exhaust_mirrors_high_area_law():
    model = MODELS["sectional-v1-as-exhaust"]
    for p in (0.15e6, 0.3e6, 0.6e6):
        for u in (2.0, 2.7, 3.0, 4.0, 5.0):
            expected = max(1e-6 * (0.1645 * u - 0.4347), 0.0) * math.sqrt(p - P0)
            assert model.flow(u, p) == pytest.approx(min(expected, 2.86e-4), rel=1e-9, abs=1e-20)


@pytest.mark.parametrize("key", ["sectional-v1", "sectional-v1-as-exhaust"])
def test_sectional_backsolve_over_mesh(key):
    """The back-solve gives the lowest voltage with the flow: u itself in region 1 and where
    region 1 cannot reach the flow; a lower voltage (in region 1, same flow) otherwise."""
    model = MODELS[key]
    cap = model.max_flow
    inverted = lowered = 0
    for p in MESH_P:
        top = model.flow(model.breakpoint, p)
        for u in MESH_U:
            m = model.flow(u, p)
            back = model.voltage_for(m, p)
            if m == 0.0:
                assert back == DZ
            elif m == cap:
                assert back == UMAX
            elif model.charging and u > model.breakpoint and m <= top:
                assert back <= model.breakpoint
                assert model.flow(back, p) == pytest.approx(m, rel=1e-9)
                lowered += 1
            else:
                assert back == pytest.approx(u, abs=1e-6), (u, p)
                inverted += 1
    assert inverted > 10000
    assert lowered > 0 if model.charging else lowered == 0


def test_sectional_backsolve_across_the_breakpoint():
    model = MODELS["sectional-v1"]
    bp = model.breakpoint
    # At 0.1 MPa the fit drops across the breakpoint: a flow region 2 gives just above it is
    # also given by a lower voltage in region 1, which the back-solve returns.
    p = 0.1e6
    below, above = model.flow(bp, p), model.flow(bp + 1e-9, p)
    assert above < 0.6 * below
    u = model.voltage_for(above, p)
    assert u < bp
    assert model.flow(u, p) == pytest.approx(above, rel=1e-9)
    assert model.voltage_for(1.01 * below, p) > bp  # only region 2 reaches it
    # At 0.5 MPa the fit jumps up: flows in between come from no voltage; the breakpoint is given.
    p = 0.5e6
    below, above = model.flow(bp, p), model.flow(bp + 1e-9, p)
    assert 0.0 < below < 0.5 * above
    assert model.voltage_for(0.5 * (below + above), p) == pytest.approx(bp, abs=1e-9)


# ------------------------------------------------------------------------------------ nozzle, ISO


def critical_ratio_nozzle():
    k = GAS.heat_capacity_ratio
    return (2 / (k + 1)) ** (k / (k - 1))


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_nozzle_is_the_isentropic_formula(index):
    model = MODELS[f"nozzle-v{index}"]
    area = float(VALVES[index - 1].model_blocks["nozzle"]["area_max"].split()[0])
    k, r_gas, t = GAS.heat_capacity_ratio, GAS.gas_constant_J_per_kgK, GAS.temperature_K
    choked = math.sqrt(k / (r_gas * t) * (2 / (k + 1)) ** ((k + 1) / (k - 1)))
    u = 3.3
    a_u = area * (u - DZ) / (UMAX - DZ)
    for p in (0.15e6, 0.3e6, 0.45e6, 0.6e6):
        pu, pd = (PS, p) if model.charging else (p, P0)
        r = pd / pu
        if r <= critical_ratio_nozzle():
            expected = a_u * pu * choked
        else:
            expected = a_u * pu * math.sqrt(2 * k / (r_gas * t * (k - 1)) * (r ** (2 / k) - r ** ((k + 1) / k)))
        assert model.flow(u, p) == pytest.approx(expected, rel=1e-12)
    # The area was chosen so that the fully open choked flow at Ps is the measured maximum.
    p_max = 0.1e6 if model.charging else PS
    assert model.flow(UMAX, p_max) == pytest.approx(VALVES[index - 1].max_flow_kg_per_s, rel=2e-3)


@pytest.mark.parametrize("index", [2, 4])
def test_nozzle_choked_exhaust_is_linear_in_pressure(index):
    """3.4: exhausting, choked, the flow is proportional to the chamber pressure."""
    model = MODELS[f"nozzle-v{index}"]
    ratios = [model.flow(3.0, p) / p for p in (0.2e6, 0.3e6, 0.4e6, 0.5e6)]
    assert max(ratios) == pytest.approx(min(ratios), rel=1e-12)
    assert model.flow(3.0, 0.15e6) / 0.15e6 < ratios[0]  # unchoked below P0/r_c


@pytest.mark.parametrize("key", [f"nozzle-v{i}" for i in (1, 2, 3, 4)] + [f"iso6358-v{i}" for i in (1, 2, 3, 4)])
def test_continuous_at_critical_and_laminar_ratios(key):
    model = MODELS[key]
    ratios = [model.critical_ratio]
    if key.startswith("iso"):
        ratios.append(model.laminar_ratio)
    u = 4.0
    for r in ratios:
        p = r * PS if model.charging else P0 / r
        lo, hi = model.flow(u, p * (1 - 1e-10)), model.flow(u, p * (1 + 1e-10))
        assert lo > 0 and hi > 0
        assert lo == pytest.approx(hi, rel=1e-6)
        # and not flat: the flow does change across a wider step (the test sees the branches)
        if r != model.critical_ratio:
            assert model.flow(u, p * 0.999) != pytest.approx(model.flow(u, p * 1.001), rel=1e-6)


@pytest.mark.parametrize("key", [f"nozzle-v{i}" for i in (1, 3)] + [f"iso6358-v{i}" for i in (1, 3)])
def test_charging_flow_falls_to_zero_at_supply(key):
    model = MODELS[key]
    pressures = [PS * (1 - 10.0 ** -k) for k in range(1, 9)]
    flows = [model.flow(4.0, p) for p in pressures]
    assert all(a > b > 0 for a, b in zip(flows, flows[1:]))
    assert flows[-1] < 1e-3 * flows[0]
    assert model.flow(4.0, PS) == 0.0
    # monotone decrease over the whole subsonic range
    dense = [model.flow(4.0, PS * (0.6 + 0.0004 * k)) for k in range(1000)]
    assert all(a >= b for a, b in zip(dense, dense[1:]))


@pytest.mark.parametrize("key", [f"nozzle-v{i}" for i in (2, 4)] + [f"iso6358-v{i}" for i in (2, 4)])
def test_exhaust_flow_falls_to_zero_at_atmosphere(key):
    model = MODELS[key]
    pressures = [P0 * (1 + 10.0 ** -k) for k in range(1, 9)]
    flows = [model.flow(4.0, p) for p in pressures]
    assert all(a > b > 0 for a, b in zip(flows, flows[1:]))
    assert flows[-1] < 1e-3 * flows[0]


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_iso6358_formula(index):
    model = MODELS[f"iso6358-v{index}"]
    c_max = float(VALVES[index - 1].model_blocks["iso6358"]["conductance_max"].split()[0])
    b = 0.3
    u = 3.3
    c_u = c_max * (u - DZ) / (UMAX - DZ)
    for p in (0.15e6, 0.3e6, 0.45e6, 0.6e6):
        pu, pd = (PS, p) if model.charging else (p, P0)
        r = pd / pu
        psi = 1.0 if r <= b else math.sqrt(1 - ((r - b) / (1 - b)) ** 2)
        expected = c_u * 1.185 * pu * psi  # T = T0 = 293.15 K
        assert model.flow(u, p) == pytest.approx(expected, rel=1e-12)
    # Laminar segment: linear in r between r_lam and 1.
    r_lam = model.laminar_ratio
    psi_lam = math.sqrt(1 - ((r_lam - b) / (1 - b)) ** 2)
    r = 0.5 * (r_lam + 1.0)
    pu = PS if model.charging else P0 / r
    p = r * PS if model.charging else P0 / r
    expected = c_u * 1.185 * pu * psi_lam * (1 - r) / (1 - r_lam)
    assert model.flow(u, p) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("key", [k for k in MODELS if k.split("-")[0] in ("nozzle", "iso6358", "ideal")])
def test_analytic_backsolve_over_mesh(key):
    """Nozzle, ISO and ideal: voltage_for(flow(u, P), P) == u wherever 0 < flow < cap; it fails
    only where the flow is zero or capped."""
    model = MODELS[key]
    cap = model.max_flow
    inverted = 0
    for p in MESH_P:
        for u in MESH_U:
            m = model.flow(u, p)
            back = model.voltage_for(m, p)
            if 0.0 < m < cap:
                assert back == pytest.approx(u, abs=1e-6), (u, p)
                inverted += 1
            elif m == 0.0:
                assert u <= model.dead_zone or outside(model, p)
                assert back == model.dead_zone
            else:
                assert back == UMAX
    assert inverted > 30000


@pytest.mark.parametrize("key", sorted(MODELS))
@settings(max_examples=200, deadline=None)
@given(fraction=st.floats(0.001, 0.999), p=st.floats(0.1e6, 0.65e6))
def test_backsolved_voltage_delivers_the_flow(key, fraction, p):
    """For a reachable flow (below what the fully open valve gives), the back-solved voltage
    delivers it (the sectional jump and the bipolynomial vertex excepted: checked above)."""
    model = MODELS[key]
    reachable = model.flow(UMAX, p)
    if reachable == 0.0:
        assert model.voltage_for(1e-5, p) == model.dead_zone
        return
    wanted = fraction * reachable
    u = model.voltage_for(wanted, p)
    got = model.flow(u, p)
    if key.startswith("sectional-v1") and model.charging:
        # Flows in the jump across the breakpoint come from no voltage: the breakpoint is given.
        if abs(u - model.breakpoint) < 1e-9:
            assert got <= wanted
            return
    if key.startswith("bipolynomial") and got != pytest.approx(wanted, rel=1e-9, abs=1e-15):
        index = int(key[-1])
        if u == model.dead_zone:
            # The dead-zone edge: the rising fit is already above the flow at the dead zone.
            assert got == 0.0
            assert d_eq_349_du(index, DZ, p) >= 0.0 and eq_349(index, DZ, p) >= wanted
        else:
            # The vertex edge: below m(vertex) the vertex is given (negative discriminant).
            a, b, c, d, e, f, g, h, i = coefficients(index)
            c2, c1 = g + h * p + i * p * p, d + e * p + f * p * p
            assert u == pytest.approx(-c1 / (2 * c2), abs=1e-9)
            assert got >= wanted
        return
    assert got == pytest.approx(wanted, rel=1e-9, abs=1e-15)


def test_the_bipolynomial_plugin_evaluates_the_one_surface_function(system):
    """Where no physical limit applies, the plugin's flow is physics.bipolynomial bit for bit."""
    from pneumo_cli.build import build_valves
    from pneumo_cli.physics import bipolynomial

    checked = 0
    for index, model in enumerate(build_valves(system, "bipolynomial")):
        coefficients = system.valves.as_list[index].model_blocks["bipolynomial"]["coefficients"]
        for u in (2.0, 2.7, 3.3, 4.1, 4.9):
            for p in (1.5e5, 2.5e5, 3.5e5, 4.5e5, 5.5e5):
                m = model.flow(u, p)
                if 0.0 < m < model.max_flow:
                    assert m == bipolynomial([float(c) for c in coefficients], u, p)
                    checked += 1
    assert checked > 40
