"""Airframe model: M of the paper's parametrisation, the FLU -> FRD conversion, rank checks, YAML errors."""

import math
import os

import numpy as np
import pytest

from hexa_offboard import cli
from hexa_offboard.airframe import (
    FLU_TO_FRD,
    Airframe,
    InertiaWarning,
    inertia_violation,
    load_airframe,
    paper_hexarotor,
    tilted_hexagon_rotors,
)
from hexa_offboard.errors import AirframeError, ConfigError

CONFIG = os.path.join(os.path.dirname(__file__), "..", "config", "airframes")


def write(tmp_path, text, name="af.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


GEOMETRY_YAML = """\
name: test-hex
mass: 1.2
inertia: [0.02, 0.02, 0.04]
geometry:
  type: tilted_hexagon
  arm_length: 0.3
  alpha_deg: {alpha}
  beta_deg: {beta}
  gamma: {gamma}
  thrust_max: 8.0
"""


# ------------------------------------------------------------------ effectiveness matrix


@pytest.mark.parametrize("alpha_deg, beta_deg, gamma", [(45.0, 0.0, 0.0), (30.0, 20.0, 0.015)])
def test_effectiveness_columns_by_hand(alpha_deg, beta_deg, gamma):
    """Rotors 1 and 2 worked out on paper (z-up, eq. 1-2, 6-7), then mapped to FRD (y, z negated).

    Rotor 1: psi = 0, angles (+a, +b): u = R_x(a) R_y(b) e3 = [sin b, -sin a cos b, cos a cos b],
    r = L e1, spin +1. Rotor 2: psi = 60 deg, angles (-a, -b):
    u = R_z(60)[-sin b, sin a cos b, cos a cos b], r = L [cos 60, sin 60, 0], spin -1.
    Column = [r x u + gamma sigma u; u] (eq. 3-5).
    """
    L = 0.4
    a, b = math.radians(alpha_deg), math.radians(beta_deg)
    M = paper_hexarotor(arm_length=L, alpha_deg=alpha_deg, beta_deg=beta_deg, gamma=gamma).effectiveness
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    c6, s6 = 0.5, math.sqrt(3.0) / 2.0
    flip = np.array([1.0, -1.0, -1.0])
    u1 = flip * np.array([sb, -sa * cb, ca * cb])
    r1 = flip * np.array([L, 0.0, 0.0])
    loc2 = np.array([-sb, sa * cb, ca * cb])
    u2 = flip * np.array([c6 * loc2[0] - s6 * loc2[1], s6 * loc2[0] + c6 * loc2[1], loc2[2]])
    r2 = flip * np.array([L * c6, L * s6, 0.0])

    def cross(p, q):
        return np.array([p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]])

    assert np.allclose(M[:, 0], np.concatenate([cross(r1, u1) + gamma * u1, u1]), rtol=0, atol=1e-14)
    assert np.allclose(M[:, 1], np.concatenate([cross(r2, u2) - gamma * u2, u2]), rtol=0, atol=1e-14)


def test_effectiveness_for_45_degrees_in_numbers():
    """alpha = 45 deg, L = 1, no drag: rotor 1 = [0, c, s, 0, s, -c] with c = s = 1/sqrt(2)."""
    h = math.sqrt(0.5)
    M = paper_hexarotor(arm_length=1.0, alpha_deg=45.0).effectiveness
    assert np.allclose(M[:, 0], [0.0, h, h, 0.0, h, -h], rtol=0, atol=1e-15)
    assert np.allclose(M[:, 1], [h * math.sqrt(3) / 2, h / 2, -h, -h * math.sqrt(3) / 2, -h / 2, -h], rtol=0, atol=1e-15)


def test_flu_to_frd_conversion_is_pinned():
    assert np.array_equal(FLU_TO_FRD, np.diag([1.0, -1.0, -1.0]))
    assert np.linalg.det(FLU_TO_FRD) == 1.0  # a rotation (pi about x), so cross products survive
    rotors = tilted_hexagon_rotors(0.25, math.radians(30.0), 0.0)
    p1, p2 = np.array(rotors[0].position), np.array(rotors[1].position)
    assert np.allclose(p1, [0.25, 0.0, 0.0])  # rotor 1 on +x (forward)
    assert p2[0] > 0 and p2[1] < 0  # psi = 60 deg is to the left in FLU, so y < 0 in FRD (right)
    assert np.allclose(p2, [0.125, -0.25 * math.sqrt(3) / 2, 0.0])
    # Positive thrust points up: -z in FRD; an untilted rotor's axis is exactly (0, 0, -1).
    for r in rotors:
        assert r.axis[2] == pytest.approx(-math.cos(math.radians(30.0)))
    assert np.allclose(tilted_hexagon_rotors(0.25, 0.0, 0.0)[3].axis, [0.0, 0.0, -1.0])


# --------------------------------------------------------------------------- rank checks


def test_conventional_hexarotor_is_refused_with_its_rank():
    af = load_airframe(os.path.join(CONFIG, "conventional_hex.yaml"))
    assert af.rank == 4 and not af.fully_actuated
    with pytest.raises(AirframeError) as exc:
        af.require_fully_actuated()
    msg = str(exc.value)
    assert "rank 4" in msg and "not fully actuated" in msg and "conventional_hex.yaml" in msg


@pytest.mark.parametrize("gamma, rank", [(0.0, 3), (0.02, 4)])
def test_untilted_geometry_is_refused(tmp_path, gamma, rank):
    """alpha = beta = 0 through the paper's geometry: all thrust axes parallel; drag adds only yaw."""
    af = load_airframe(write(tmp_path, GEOMETRY_YAML.format(alpha=0.0, beta=0.0, gamma=gamma)))
    assert af.rank == rank
    with pytest.raises(AirframeError, match=f"rank {rank} < 6"):
        af.require_fully_actuated()


def test_tilted_geometry_is_accepted(tmp_path):
    af = load_airframe(write(tmp_path, GEOMETRY_YAML.format(alpha=40.0, beta=0.0, gamma=0.01)))
    assert af.require_fully_actuated() is af and af.rank == 6


# --------------------------------------------------------------------------- YAML errors


@pytest.mark.parametrize(
    "text, key, words",
    [
        (GEOMETRY_YAML.format(alpha=40, beta=0, gamma=0) + "colour: red\n", "colour", "unknown key"),
        (GEOMETRY_YAML.format(alpha=40, beta=0, gamma=0).replace("mass: 1.2", "mass: heavy"), "mass", "expected a number"),
        (GEOMETRY_YAML.format(alpha="forty", beta=0, gamma=0), "geometry.alpha_deg", "expected a number"),
        (GEOMETRY_YAML.format(alpha=40, beta=0, gamma=0).replace("  beta_deg", "  beta_dge"), "geometry.beta_dge",
         "unknown key"),
        (GEOMETRY_YAML.format(alpha=40, beta=0, gamma=0).replace("  arm_length", "  arm_lenght"), "geometry.arm_length",
         "required key is missing"),
        (GEOMETRY_YAML.format(alpha=120, beta=0, gamma=0), "geometry.alpha_deg", "<= 90"),
    ],
)
def test_yaml_errors_name_file_and_key(tmp_path, text, key, words):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_airframe(path)
    err = exc.value
    assert err.source == path and err.key is not None and err.key.startswith(key.split(".")[0])
    assert key in str(err) and words in str(err) and path in str(err)


def test_missing_airframe_file_is_a_config_error(tmp_path, capsys):
    path = str(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="file not found") as exc:
        load_airframe(path)
    assert exc.value.source == path
    assert cli.main(["design", "--airframe", path]) == 2
    err = capsys.readouterr().err
    assert path in err and "Traceback" not in err


# ------------------------------------------------------------------- realistic airframe


def test_realistic_airframe_hovers_at_every_orientation_with_margin():
    """Hovering at attitude R needs the body force m g (R^T up) at zero torque, i.e. every body
    direction d: lambda = M^-1 [0; m g d]. lambda_k is largest (most negative) for d along (against)
    row k of M^-1[:, 3:], where it equals +m g |row k| (-m g |row k|); the margin is the thrust
    limit of that sign over the largest of these (reverse thrust is the weaker here)."""
    from hexa_offboard.design import airframe_report

    af = load_airframe(os.path.join(CONFIG, "tilted_hex_1p5kg.yaml"))
    af.require_fully_actuated()
    weight = af.mass * 9.81
    B = np.linalg.inv(af.effectiveness)[:, 3:]
    worst = []
    for k in range(6):
        for sign in (1.0, -1.0):
            d = sign * B[k] / np.linalg.norm(B[k])
            lam = B @ (weight * d)
            assert np.allclose(af.effectiveness @ lam, np.concatenate([np.zeros(3), weight * d]))
            worst.append(np.max(np.where(lam > 0, lam / af.thrust_max, lam / af.thrust_min)))
    margin = 1.0 / max(worst)
    assert margin > 1.2
    assert airframe_report(af).hover_margin == pytest.approx(margin, rel=1e-9)
    # Any other orientation needs less of the worst rotor.
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lam = d @ (weight * B.T)
    assert np.max(np.where(lam > 0, lam / af.thrust_max, lam / af.thrust_min)) <= max(worst) + 1e-12


def test_paper_config_matches_the_parametrisation():
    af = load_airframe(os.path.join(CONFIG, "paper_hexarotor.yaml"))
    ref = Airframe("ref", 0.6, np.diag([0.5, 0.5, 2.0]), tilted_hexagon_rotors(0.5, math.radians(45.0), 0.0, thrust_max=10.0))
    assert np.allclose(af.effectiveness, ref.effectiveness, rtol=0, atol=1e-15)
    assert af.mass == 0.6 and np.allclose(af.inertia, np.diag([0.5, 0.5, 2.0]))


def test_misspelt_required_key_is_pointed_out(tmp_path):
    from hexa_offboard.airframe import load_airframe
    from hexa_offboard.errors import ConfigError

    path = tmp_path / "typo.yaml"
    path.write_text("mas: 1.0\ninertia: [1, 1, 1]\nrotors: []\n")
    with pytest.raises(ConfigError) as exc:
        load_airframe(str(path))
    assert exc.value.key == "mass" and "'mas'" in str(exc.value)


# ------------------------------------------------------------------ physical inertia (issue 14)

PAPER_YAML = os.path.join(CONFIG, "paper_hexarotor.yaml")


def test_inertia_triangle_inequality():
    assert inertia_violation(np.diag([0.021, 0.021, 0.038])) is None
    assert inertia_violation(np.diag([0.02, 0.02, 0.04])) is None  # a flat plate: equality
    assert "0.5 + 0.5 >= 2" in inertia_violation(np.diag([0.5, 0.5, 2.0]))
    # rotated: the principal moments count, not the diagonal
    c, s = math.cos(0.3), math.sin(0.3)
    Q = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    assert inertia_violation(Q @ np.diag([0.5, 0.5, 2.0]) @ Q.T) is not None


def test_unphysical_inertia_is_refused_unless_switched_off(tmp_path):
    import yaml

    with open(PAPER_YAML) as fh:
        data = yaml.safe_load(fh)
    del data["inertia_check"]
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as exc:
        load_airframe(str(path))
    assert exc.value.key == "inertia" and exc.value.source == str(path)
    assert "triangle inequality" in exc.value.reason and "inertia_check: off" in exc.value.reason
    with pytest.warns(InertiaWarning, match="accepted because inertia_check is off"):
        af = load_airframe(PAPER_YAML)  # the repository's paper airframe says inertia_check: off
    assert np.allclose(af.inertia, np.diag([0.5, 0.5, 2.0]))
