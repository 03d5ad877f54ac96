"""Which replies a bridge renders: its own poses only, and never an overtaken one."""

import numpy as np

from haptic_bridge.replies import ReplyKind, ReplyMatcher


def _sent(matcher, keys):
    for i, key in enumerate(keys):
        matcher.sent(key, np.array([0.0, 0.0, 0.001 * i]))


def test_a_reply_to_an_older_pose_than_one_rendered_is_overtaken_per_topic():
    m = ReplyMatcher(tolerance_m=1e-4)
    _sent(m, [100, 200, 300])
    assert not m.overtaken('proxy', 100)          # nothing rendered yet
    m.rendered('proxy', 300)
    assert m.overtaken('proxy', 100) and m.overtaken('proxy', 200)
    assert not m.overtaken('proxy', 300)          # the same pose answered again is fine
    assert not m.overtaken('feedback', 100)       # each reply topic keeps its own order
    m.rendered('proxy', 200)                      # never moves the newest back
    assert m.overtaken('proxy', 200)


def test_order_is_the_bridges_send_order_not_the_stamp_value():
    """A clock that jumps back (simulated time restarting) must not silence the replies."""
    m = ReplyMatcher(tolerance_m=1e-4)
    _sent(m, [5_000, 6_000])
    m.rendered('proxy', 6_000)
    _sent(m, [10])                                # the clock restarted: a smaller stamp
    assert not m.overtaken('proxy', 10)
    m.rendered('proxy', 10)
    assert m.overtaken('proxy', 6_000)
    assert m.latest()[0] == 10


def test_unknown_and_forgotten_stamps_are_not_ours_and_not_overtaken():
    m = ReplyMatcher(tolerance_m=1e-4, capacity=2)
    _sent(m, [1, 2, 3])                           # 1 is forgotten
    m.rendered('proxy', 3)
    assert not m.ours(1) and not m.overtaken('proxy', 1)
    assert m.classify(1, np.zeros(3)) is ReplyKind.NOT_OURS
    assert m.classify(2, np.array([0.0, 0.0, 0.001])) is ReplyKind.FREE_SPACE
    assert m.classify(2, np.array([0.0, 0.0, 0.003])) is ReplyKind.CONTACT
