import numpy as np

from mapl.teachers.votes import vote


def test_majority_and_soft_labels():
    answers = np.array([[0, 1, 2, 0, 1], [0, 1, 2, 1, 1], [1, 1, 2, 0, 2]])  # K=3 votes for 5 pairs
    v = vote(answers)
    assert v.label.tolist() == [0.0, 1.0, 0.5, 0.0, 1.0]
    np.testing.assert_allclose(v.soft, [1 / 3, 1.0, 0.5, 1 / 3, 2.5 / 3])
    assert v.counts.tolist() == [[2, 1, 0], [0, 3, 0], [0, 0, 3], [2, 1, 0], [0, 2, 1]]


def test_ties_become_equal():
    v = vote(np.array([[0, 0, 1], [1, 2, 2], [2, 1, 0]]))  # 1-1-1 ties everywhere
    assert v.label.tolist() == [0.5, 0.5, 0.5]
    v = vote(np.array([[0, 2], [1, 0]]))  # K=2: 0 vs 1 and 2 vs 0
    assert v.label.tolist() == [0.5, 0.5]
    np.testing.assert_allclose(v.soft, [0.5, 0.25])


def test_missing_answers_do_not_vote():
    v = vote(np.array([[0, -1, -1], [-1, -1, 1], [0, -1, -1]]))
    assert v.counts.sum(axis=1).tolist() == [2, 0, 1]
    assert v.label[0] == 0.0 and np.isnan(v.label[1]) and v.label[2] == 1.0
    assert v.voted.tolist() == [True, False, True]


def test_single_vote():
    v = vote(np.array([[2, 0, 1]]))
    assert v.label.tolist() == [0.5, 0.0, 1.0] and v.soft.tolist() == [0.5, 0.0, 1.0]
