"""The stack data model: validation and the errors it raises."""

import numpy as np
import pytest

import hqp


def test_equality_copies_and_freezes_its_rows():
    A = np.eye(3)
    task = hqp.Equality(A, [1, 2, 3], name="t")
    A[0, 0] = 5.0
    assert task.A[0, 0] == 1.0
    with pytest.raises(ValueError):
        task.A[0, 0] = 2.0


def test_single_row_and_scalar_bounds_are_broadcast():
    row = hqp.Equality([1.0, 2.0], 3.0)
    assert row.A.shape == (1, 2) and row.b.shape == (1,)
    box = hqp.Inequality(np.eye(2), -1.0, np.inf)
    np.testing.assert_array_equal(box.lower, [-1.0, -1.0])


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: hqp.Equality(np.eye(3), [1, 2], name="contact"), r"'contact'.*\(3,\).*\(2,\)"),
        (lambda: hqp.Equality(np.zeros((2, 2, 2)), [0, 0], name="x"), "2-D"),
        (lambda: hqp.Equality([[np.nan, 1.0]], [0.0], name="goal"), "'goal'.*NaN"),
        (lambda: hqp.Equality([[np.inf, 1.0]], [0.0]), "NaN or inf"),
        (lambda: hqp.Equality([[1.0, 1.0]], [np.inf]), "b contains inf"),
        (lambda: hqp.Inequality(np.eye(2), [0, 2], [1, 1], name="limits"), r"'limits'.*row 1"),
        (lambda: hqp.Inequality(np.eye(2), [0, np.nan], [1, 1]), "lower contains NaN"),
        (lambda: hqp.Inequality(np.eye(2), [0, 0], [1, 1, 1]), r"upper must have shape \(2,\)"),
        (lambda: hqp.Inequality(np.eye(1), [np.inf], [np.inf]), "infeasible"),
    ],
)
def test_bad_rows_raise_invalid_task_naming_the_task(make, match):
    with pytest.raises(hqp.InvalidTask, match=match):
        make()


def test_invalid_task_is_a_value_error_and_an_hqp_error():
    assert issubclass(hqp.InvalidTask, ValueError)
    assert issubclass(hqp.InvalidTask, hqp.HQPError)
    assert issubclass(hqp.UnsupportedTask, hqp.HQPError)
    assert issubclass(hqp.SolverError, hqp.HQPError)


def test_level_rejects_mixed_widths_and_non_tasks():
    with pytest.raises(hqp.InvalidTask, match=r"'b' has 3 columns but task 'a' has 2"):
        hqp.Level([hqp.Equality(np.eye(2), [0, 0], "a"), hqp.Equality(np.eye(3), [0, 0, 0], "b")])
    with pytest.raises(hqp.InvalidTask, match="expected hqp.Equality or hqp.Inequality"):
        hqp.Level([np.eye(2)])


def test_stack_rejects_mixed_widths_and_bad_bounds():
    two = hqp.Level([hqp.Equality(np.eye(2), [0, 0])], name="two")
    three = hqp.Level([hqp.Equality(np.eye(3), [0, 0, 0])], name="three")
    with pytest.raises(hqp.InvalidTask, match=r"level 1 \('three'\) has 3 columns"):
        hqp.Stack([two, three])
    with pytest.raises(hqp.InvalidTask, match=r"lb must have shape \(2,\)"):
        hqp.Stack([two], lb=np.zeros(3))
    with pytest.raises(hqp.InvalidTask, match="lb > ub at index 1"):
        hqp.Stack([two], lb=[0, 2], ub=[1, 1])
    with pytest.raises(hqp.InvalidTask, match="cannot infer n"):
        hqp.Stack([hqp.Level([])])


def test_level_stacks_rows_in_task_order():
    level = hqp.Level(
        [
            hqp.Equality([[1.0, 0.0]], [1.0], "e1"),
            hqp.Inequality([[0.0, 1.0]], [-1.0], [1.0], "i1"),
            hqp.Equality([[0.0, 2.0]], [2.0], "e2"),
        ]
    )
    np.testing.assert_array_equal(level.A, [[1, 0], [0, 2]])
    np.testing.assert_array_equal(level.b, [1, 2])
    np.testing.assert_array_equal(level.C, [[0, 1]])
    assert [t.name for t in level.equalities] == ["e1", "e2"]


def test_unknown_solver_lists_the_available_ones():
    stack = hqp.Stack([hqp.Level([hqp.Equality(np.eye(2), [1, 1])])])
    with pytest.raises(ValueError, match="available on this machine: proxsuite"):
        hqp.solve(stack, solver="gurobi")
    with pytest.raises(ValueError, match="does not take option"):
        hqp.make_solver("proxsuite", bogus=1)
