"""CavTracker: the one owner of status changes, and what changed in the current step."""

from gitsr.envs.tracker import ABSENT, COLLIDED, DRIVING, EXITED, LEFT_END, PENDING, CavTracker


def test_an_episode_of_three_cavs():
    t = CavTracker(4)
    t.start([0, 1, 2], milestone_due=[1])  # CAV 3 is not in the scenario
    assert t.status.tolist() == [PENDING, PENDING, PENDING, ABSENT] and not t.all_done
    for i in (0, 1, 2):
        t.depart(i)
    assert t.status.tolist() == [DRIVING] * 3 + [ABSENT]
    t.begin()
    assert t.milestone_due(1) and not t.milestone_due(0)
    t.reach_milestone(1)
    assert t.reached == [1] and not t.milestone_due(1)
    t.begin()
    assert t.reached == []  # paid in its step only
    t.finish(0, EXITED)
    t.collide([1, 2])  # one collision of two CAVs
    assert t.exited == [0] and t.collided == [0, 1, 1, 0] and t.n_collisions == 1 and t.collisions == 1
    assert t.status.tolist() == [EXITED, COLLIDED, COLLIDED, ABSENT] and t.all_done
    t.begin()
    assert t.n_collisions == 0 and t.collided == [0] * 4 and t.collisions == 1 and t.exited == []


def test_a_failure_is_not_an_exit():
    t = CavTracker(1)
    t.start([0], [])
    t.depart(0)
    t.finish(0, LEFT_END)
    assert t.exited == [] and t.all_done
