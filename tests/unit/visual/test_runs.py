import numpy as np

from robotstack.localizers.visual.runs import expand_runs


def test_expand_runs_lists_each_element_with_its_run_and_position() -> None:
    run, position = expand_runs(np.array([2, 0, 3]))
    assert run.tolist() == [0, 0, 2, 2, 2]
    assert position.tolist() == [0, 1, 0, 1, 2]


def test_expand_runs_of_nothing() -> None:
    run, position = expand_runs(np.zeros(4, np.int64))
    assert len(run) == 0
    assert len(position) == 0
