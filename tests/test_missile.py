"""Missile files: the bundled report missiles, the format, RASP import, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from malinv import InputError, load_missile, read_eng
from malinv.dynamics.missile import Table
from malinv.units import INCH_M, LBF_N, SLUG_KG, UnitError, parse_unit

BUNDLED = Path(__file__).parents[1] / "src" / "malinv" / "missiles" / "report-typical.toml"


def test_bundled_missiles_load_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    typical = load_missile("report-typical")
    square = load_missile("report-square-wave")
    assert typical.law == "proportional" and square.law == "constant"
    assert typical.nozzle_z_m == pytest.approx(-135 * INCH_M)
    assert typical.thrust_arm_m == pytest.approx(135 * INCH_M)


def test_report_typical_matches_the_report_equations(typical):
    """Eqs. 48-52 (thrust, with its jumps), 61-68 (mass properties)."""
    thrust = typical.thrust_n
    for t, lb in [
        (0.02, 6000.0),
        (0.3, 18333.33 * 0.3 + 14000),
        (0.8, 26000.0),
        (0.92, -520000 * 0.92 + 494000),
        (1.1, 0.0),
    ]:
        assert thrust(t)[0] == pytest.approx(lb * LBF_N, rel=1e-12)
    left, right = thrust.limits(0.05)
    assert left == pytest.approx(15000 * LBF_N) and right == pytest.approx(14916.6665 * LBF_N)
    left, right = thrust.limits(0.65)
    assert left == pytest.approx(25916.6645 * LBF_N) and right == pytest.approx(26000 * LBF_N)
    slug_in2 = SLUG_KG * INCH_M**2
    assert typical.transverse_inertia_kg_m2(0.5)[0] == pytest.approx(
        (-22428.59 * 0.5 + 39196.92) * slug_in2, rel=1e-12
    )
    assert typical.roll_inertia_kg_m2(2.0)[0] == pytest.approx(29.2717 * slug_in2, rel=1e-12)
    assert typical.weight_n(0.5)[0] == pytest.approx((-87.589 * 0.5 + 250.19) * LBF_N)
    poly = np.array(typical.static_moment_poly_n_m) / (LBF_N * INCH_M)
    np.testing.assert_allclose(poly, [-15391.2, 8966.3, -1252.619])


def test_slug_in2_unit_gives_exactly_twelve():
    """1 in-lbf / 1 slug-in^2 = 12 rad/s^2 with exact factors (docs/errata.md, 1)."""
    torque, _ = parse_unit("lbf*in")
    inertia, _ = parse_unit("slug*in^2")
    assert torque / inertia == pytest.approx(12.0, rel=1e-15)


def test_unit_parser():
    assert parse_unit("ft/s^2")[0] == pytest.approx(0.3048)
    assert parse_unit("kg m^2")[1] == (1, 2, 0)
    assert parse_unit("slug-ft^2")[0] == pytest.approx(SLUG_KG * 0.3048**2)
    with pytest.raises(UnitError):
        parse_unit("furlong")


def test_table_jump_and_zero_outside():
    table = Table(np.array([0.0, 1.0, 1.0, 2.0]), np.array([0.0, 1.0, 3.0, 3.0]), hold=False)
    assert table.limits(1.0) == (1.0, 3.0)
    assert table.limits(2.0) == (3.0, 0.0)
    assert table.limits(0.0) == (0.0, 0.0)
    np.testing.assert_allclose(table(np.array([0.5, 1.5, 5.0])), [0.5, 3.0, 0.0])


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ('thrust_arm = { value = 135.0, unit = "in" }\n', "", "geometry.thrust_arm"),
        (
            'unit = "slug*in^2" }\ntransverse',
            'unit = "slug*furlong^2" }\ntransverse',
            "mass_properties.roll_inertia.unit",
        ),
        ("[0.0, 0.05, 0.05, 0.65", "[0.0, 0.05, 0.04, 0.65", "thrust.time.values[2]"),
        (
            "[39196.92, 17889.7595]",
            "[-39196.92, 17889.7595]",
            "mass_properties.transverse_inertia.values[0]",
        ),
        ("[250.19, 166.98045]", "[250.19, -1.0]", "mass_properties.weight.values[1]"),
        ("[250.19, 166.98045]", "[nan, 166.98045]", "mass_properties.weight.values[0]"),
        ("[250.19, 166.98045]", "[250.19]", "mass_properties.weight.values"),
        ('law = "proportional"', 'law = "sometimes"', "malalignment.law"),
        ('format = "malinv-missile/1"', 'format = "malinv-missile/9"', "format"),
        (
            'nozzle_z = { value = -135.0, unit = "in" }',
            'nozzle_z = { value = "far", unit = "in" }',
            "geometry.nozzle_z.value",
        ),
    ],
)
def test_bad_missile_files_name_the_field(tmp_path, old, new, field):
    text = BUNDLED.read_text()
    assert old in text
    path = _write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(InputError) as info:
        load_missile(str(path))
    message = str(info.value)
    assert str(path) in message and field in message
    assert "\n" not in message


def test_a_missing_section_is_named(tmp_path):
    text = BUNDLED.read_text()
    start = text.index("[mass_properties]")
    end = text.index("[environment]")
    path = _write(tmp_path, text[:start] + text[end:])
    with pytest.raises(InputError, match=r"mass_properties\.time: missing field"):
        load_missile(str(path))


def test_not_toml(tmp_path):
    with pytest.raises(InputError, match="not valid TOML"):
        load_missile(str(_write(tmp_path, "this is = = not toml")))


def test_unknown_name():
    with pytest.raises(InputError, match="no such missile file"):
        load_missile("report-atypical")


ENG = """; a small motor
M1000 98 732 0 4.5 8.2 Test
0.1 800.0
0.5 1200.0
1.0 900.0
1.2 0.0
"""


def test_rasp_file_imports(tmp_path):
    eng = tmp_path / "motor.eng"
    eng.write_text(ENG)
    thrust = read_eng(eng)
    np.testing.assert_allclose(thrust.time_s, [0.0, 0.1, 0.5, 1.0, 1.2])
    np.testing.assert_allclose(thrust(np.array([0.05, 0.3])), [400.0, 1000.0])
    text = BUNDLED.read_text()
    start, end = text.index("[thrust]"), text.index("[malalignment]")
    toml = text[:start] + '[thrust]\neng = "motor.eng"\n\n' + text[end:]
    missile = load_missile(str(_write(tmp_path, toml)))
    assert missile.thrust_n(0.3)[0] == pytest.approx(1000.0)


@pytest.mark.parametrize(
    ("body", "where"),
    [
        ("; only a comment\n", "no RASP header"),
        ("M1000 98 732\n0.1 800\n", "line 1"),
        ("M1000 98 732 0 4.5 8.2 Test\n0.1 abc\n", "line 2"),
        ("M1000 98 732 0 4.5 8.2 Test\n0.2 800\n0.1 900\n", "line 3"),
        ("M1000 98 732 0 4.5 8.2 Test\n0.1 -5\n", "line 2"),
    ],
)
def test_bad_rasp_files(tmp_path, body, where):
    eng = tmp_path / "bad.eng"
    eng.write_text(body)
    with pytest.raises(InputError) as info:
        read_eng(eng)
    assert where in str(info.value) and str(eng) in str(info.value)


def test_unknown_fields_are_rejected(tmp_path):
    text = BUNDLED.read_text() + '\n[pivot]\nfriction_rat = { value = 0.1, unit = "rad/s" }\n'
    with pytest.raises(InputError, match=r"pivot\.friction_rat: unknown field"):
        load_missile(str(_write(tmp_path, text)))
    text = BUNDLED.read_text() + "\n[pivots]\n"
    with pytest.raises(InputError, match="pivots: unknown field"):
        load_missile(str(_write(tmp_path, text)))


def test_pivot_and_unbalance_fields_are_read(tmp_path):
    text = BUNDLED.read_text() + (
        '\n[pivot]\nroll_damping = { value = 2.0, unit = "lbf*in*s" }\n'
        'friction_rate = { value = 0.5, unit = "rad/s" }\n'
        '[unbalance]\ncg_offset_x = { value = 0.1, unit = "in" }\n'
    )
    missile = load_missile(str(_write(tmp_path, text)))
    assert missile.roll_damping_n_m_s == pytest.approx(2.0 * LBF_N * INCH_M)
    assert missile.friction_rate_rad_s == 0.5
    assert missile.cg_offset_m == pytest.approx((0.1 * INCH_M, 0.0))
    assert parse_unit("kg*m**2")[1] == (1, 2, 0)


@pytest.mark.parametrize("hold", [True, False])
def test_a_table_evaluates_vectors_as_its_right_limits(hold):
    from malinv.dynamics.missile import Table

    table = Table(np.array([0.0, 0.05, 0.05, 0.6, 0.65, 0.65, 1.0]),
                  np.array([0.0, 3.0, 3.2, 2.0, 1.9, 1.5, 0.0]), hold)  # fmt: skip
    tau = np.concatenate([np.linspace(-0.5, 1.5, 2001), table.time_s])
    want = np.array([table.limits(float(s))[1] for s in tau])
    np.testing.assert_array_equal(table(tau), want)
    assert table(0.05)[0] == 3.2 and table(0.65)[0] == 1.5  # right-continuous at a step


# The [unbalance] table in a balancing machine's units. At ignition the report's missile
# has m = 250.19 lbf / 32.174 ft/s^2 = 113.48 kg; its central transverse inertia less its
# roll inertia, I_tc - I_r, is what a couple unbalance is divided by.
def _typical_at_ignition():
    weight = 250.19 * 4.4482216152605
    mass = weight / (32.174 * 0.3048)
    slug_in2 = 4.4482216152605 / 0.3048 * INCH_M**2
    cg_z = -15391.2 * 4.4482216152605 * INCH_M / weight
    gap = 39196.92 * slug_in2 - mass * cg_z**2 - 43.155 * slug_in2
    return mass, gap


@pytest.mark.parametrize(
    ("table", "offset_m", "couple_kg_m2"),
    [
        ('static = { value = 12, unit = "g mm", angle = { value = 30, unit = "deg" } }',
         12e-6 * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)]), None),
        ('static_x = { value = 0.5, unit = "oz in" }\nstatic_y = { value = -0.25, unit = "oz*in" }',
         np.array([0.5, -0.25]) * 0.028349523125 * INCH_M, None),
        ('couple = { value = 3000, unit = "g mm^2", angle = { value = 120, unit = "deg" } }',
         None, 3000e-9 * np.array([np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)])),
        ('couple_x = { value = 40, unit = "oz in^2" }\ncouple_y = { value = 0, unit = "oz in^2" }',
         None, np.array([40.0, 0.0]) * 0.028349523125 * INCH_M**2),
        ('cg_offset_y = { value = 0.004, unit = "in" }\ntilt_x = { value = 0.05, unit = "mrad" }',
         None, None),
    ],
)  # fmt: skip
def test_a_balancing_machines_unbalance_becomes_a_cg_offset_and_a_tilt(
    tmp_path, table, offset_m, couple_kg_m2
):
    """Static unbalance U = m e: the CG offset is U over the mass at ignition. Couple
    unbalance (its vector in the plane nearer the nose): the principal axes tilt by
    asin(2|U| / (I_tc - I_r)) / 2 about z x U turned back, to first order U / (I_tc - I_r),
    toward the vector (the tilt vector is (-U_y, U_x) times that over |U|)."""
    missile = load_missile(str(_write(tmp_path, BUNDLED.read_text() + f"\n[unbalance]\n{table}\n")))
    mass, gap = _typical_at_ignition()
    assert missile.at_ignition()[0] == pytest.approx(mass, rel=1e-14)
    central, roll = missile.at_ignition()[2:]
    assert central - roll == pytest.approx(gap, rel=1e-12)
    if offset_m is not None:
        np.testing.assert_allclose(missile.cg_offset_m, offset_m / mass, rtol=1e-14)
        assert missile.tilt_rad == (0.0, 0.0)
    if couple_kg_m2 is not None:
        size = np.hypot(*couple_kg_m2)
        angle = 0.5 * np.arcsin(2 * size / gap)
        want = angle * np.array([-couple_kg_m2[1], couple_kg_m2[0]]) / size
        np.testing.assert_allclose(missile.tilt_rad, want, rtol=1e-13, atol=1e-300)
        assert np.hypot(*missile.tilt_rad) == pytest.approx(size / gap, rel=1e-9)  # first order
        assert missile.cg_offset_m == (0.0, 0.0)
    if offset_m is None and couple_kg_m2 is None:
        assert missile.cg_offset_m == (0.0, pytest.approx(0.004 * INCH_M))
        assert missile.tilt_rad == (pytest.approx(5e-5), 0.0)


def test_the_tilt_of_a_couple_unbalance_has_the_products_of_inertia_the_machine_measured(tmp_path):
    """The model's central inertia at ignition, from the tilt the file's couple unbalance
    gives, has products of inertia (J_xz, J_yz) = -U: a pair of masses at the
    unbalance's angle in the plane nearer the nose and opposite in the other."""
    from malinv.dynamics import model
    from malinv.dynamics.simulation import Setup, step_params

    table = 'couple = { value = 3e5, unit = "g mm^2", angle = { value = 0.7, unit = "rad" } }'
    missile = load_missile(str(_write(tmp_path, BUNDLED.read_text() + f"\n[unbalance]\n{table}\n")))
    setup = Setup(missile)
    knots, coeffs = setup.segments()
    seg = coeffs[int(np.searchsorted(knots, 0.0, side="right"))]
    p = step_params(0, 0, 0, 1, 0, 0, *missile.tilt_rad)
    ps, ss, cs = model.ca.SX.sym("p", 8), model.ca.SX.sym("s", 11), model.ca.SX.sym("c", 10)
    j = model.inertia_and_loads(0, ss, cs, model.body(ps))[0]
    pivot = np.asarray(model.ca.Function("j", [ps, ss, cs], [j])(p, seg, setup.constants()))
    u = 3e5 * 1e-9 * np.array([np.cos(0.7), np.sin(0.7)])
    np.testing.assert_allclose([pivot[0, 2], pivot[1, 2]], -u, rtol=1e-12)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('cg_offset_x = { value = 0.01, unit = "in" }\nstatic_y = { value = 1, unit = "g mm" }',
         r"unbalance\.static_x: gives the static unbalance again \(unbalance\.cg_offset_x"),
        ('couple_x = { value = 1, unit = "g mm^2" }\n'
         'couple = { value = 1, unit = "g mm^2", angle = { value = 0, unit = "deg" } }',
         r"unbalance\.couple: gives the couple unbalance again"),
        ('tilt_y = { value = 1e-5 }\ncouple_y = { value = 1, unit = "g mm^2" }',
         r"unbalance\.couple_x: gives the couple unbalance again"),
        ('static = { value = 12, unit = "g mm" }', r"unbalance\.static\.angle: missing field"),
        ('static = { value = -12, unit = "g mm", angle = { value = 0 } }',
         r"unbalance\.static\.value: must not be negative"),
        ('static_x = { value = 12, unit = "g mm^2" }',
         r"unbalance\.static_x\.unit: unit 'g mm\^2' is not a static unbalance"),
        ('couple_x = { value = 12, unit = "g mm" }',
         r"unbalance\.couple_x\.unit: unit 'g mm' is not a moment of inertia"),
        ('couple_x = { value = 5e7, unit = "kg m^2" }', r"unbalance\.couple_x: a couple unbalance"),
        ('static = { value = 1, unit = "g mm", angel = { value = 0 } }',
         r"unbalance\.static\.angel: unknown field"),
    ],
)  # fmt: skip
def test_bad_unbalance_tables_name_the_field(tmp_path, table, message):
    path = _write(tmp_path, BUNDLED.read_text() + f"\n[unbalance]\n{table}\n")
    with pytest.raises(InputError, match=message) as info:
        load_missile(str(path))
    assert "\n" not in str(info.value) and str(path) in str(info.value)
