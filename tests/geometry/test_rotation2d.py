"""2D rotation (3.13) and the classification of linear maps by the rules (3.9)-(3.11).

References: the chapter's formula (3.13), the eight matrices of Fig. 3.5 with the
text's own verdict on each, and the rules (3.9)-(3.11) checked with numpy.
"""

import numpy as np
import pytest

import camfit


@pytest.mark.parametrize("theta", [0.0, 0.3, np.pi / 2, np.pi, -2.1, 5.9])
def test_rotation_2d_is_formula_3_13(theta):
    expected = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    np.testing.assert_allclose(camfit.geometry.rotation_2d(theta), expected, rtol=0, atol=1e-15)


def test_rotation_2d_turns_counter_clockwise():
    # A quarter turn sends the x axis (1, 0) to the y axis (0, 1) (Fig. 3.6: theta from the x axis).
    np.testing.assert_allclose(camfit.geometry.rotation_2d(np.pi / 2) @ np.array([1.0, 0.0]), [0.0, 1.0], atol=1e-15)


def test_rotation_2d_satisfies_rules_and_angles_add():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-np.pi, np.pi, 2)
    Ra, Rb = np.asarray(camfit.geometry.rotation_2d(a)), np.asarray(camfit.geometry.rotation_2d(b))
    # (3.9) unit columns, (3.10) orthogonal columns, (3.11) det = +1.
    np.testing.assert_allclose(np.sum(Ra * Ra, 0), [1.0, 1.0], atol=1e-15)
    assert abs(Ra[0, 0] * Ra[0, 1] + Ra[1, 0] * Ra[1, 1]) < 1e-15
    assert abs(np.linalg.det(Ra) - 1.0) < 1e-15
    # 2D rotations commute and their angles add (§3.2: the axis is always the same).
    np.testing.assert_allclose(Ra @ Rb, np.asarray(camfit.geometry.rotation_2d(a + b)), atol=1e-15)
    np.testing.assert_allclose(Ra @ Rb, Rb @ Ra, atol=1e-15)


# Fig. 3.5, with the text's description of each of the eight matrices.
FIG_3_5 = [
    ("identity (x,y)->(x,y)", [[1, 0], [0, 1]], "rotation"),
    ("mirror (x,y)->(-x,y)", [[-1, 0], [0, 1]], "reflection"),
    ("scale (x,y)->(2x,2y)", [[2, 0], [0, 2]], "scaling"),
    ("stretch in y", [[1, 0], [0, 2]], "scaling"),
    ("mirror of a mirror = rotation by pi", [[-1, 0], [0, -1]], "rotation"),
    ("shear (x,y)->(x+y,y)", [[1, 1], [0, 1]], "shear"),
    ("shear in y (x,y)->(x,x+y)", [[1, 0], [1, 1]], "shear"),
    ("singular (x,y)->(x+y,x+y)", [[1, 1], [1, 1]], "singular"),
]


@pytest.mark.parametrize("name,M,kind", FIG_3_5, ids=[c[0] for c in FIG_3_5])
def test_fig_3_5_classification(name, M, kind):
    result = camfit.geometry.classify_linear_map(M)
    assert result.kind == kind
    M = np.asarray(M, dtype=float)
    # The reported rule values are the numpy ones.
    assert result.determinant == pytest.approx(np.linalg.det(M), abs=1e-12)
    assert result.unit_columns == bool(np.allclose(np.linalg.norm(M, axis=0), 1.0))
    assert result.orthogonal_columns == bool(abs(M[:, 0] @ M[:, 1]) < 1e-12)


def test_fig_3_5_points_map_as_the_text_says():
    # The text writes each map as (x,y) -> (x', y'); check the matrices above do that.
    x, y = 0.7, -1.3
    maps = {
        "mirror (x,y)->(-x,y)": (-x, y),
        "scale (x,y)->(2x,2y)": (2 * x, 2 * y),
        "shear (x,y)->(x+y,y)": (x + y, y),
        "shear in y (x,y)->(x,x+y)": (x, x + y),
        "singular (x,y)->(x+y,x+y)": (x + y, x + y),
    }
    table = {c[0]: np.asarray(c[1], float) for c in FIG_3_5}
    for name, expected in maps.items():
        np.testing.assert_allclose(table[name] @ np.array([x, y]), expected, atol=1e-15)
    # "The mirror of a mirror" is the rotation by pi of (3.13).
    np.testing.assert_allclose(table["mirror of a mirror = rotation by pi"], camfit.geometry.rotation_2d(np.pi), atol=1e-15)


def test_rotation_2d_classifies_as_rotation_and_near_miss_does_not():
    R = np.asarray(camfit.geometry.rotation_2d(1.234))
    assert camfit.geometry.classify_linear_map(R).kind == "rotation"
    assert camfit.geometry.classify_linear_map(1.001 * R).kind == "scaling"
    assert camfit.geometry.classify_linear_map(R @ np.array([[1.0, 0.0], [0.0, -1.0]])).kind == "reflection"


@pytest.mark.parametrize(
    "M,kind",
    [
        (np.asarray(camfit.ypr_to_matrix(0.3, -0.4, 1.1)), "rotation"),
        (np.diag([1.0, 1.0, -1.0]), "reflection"),
        (np.diag([1.0, 2.0, 3.0]), "scaling"),
        ([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "shear"),
        ([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]], "singular"),
    ],
    ids=["rotation", "reflection", "scaling", "shear", "singular"],
)
def test_classify_3x3(M, kind):
    assert camfit.geometry.classify_linear_map(M).kind == kind
