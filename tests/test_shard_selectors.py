"""A shard's fetch as key expressions: each stored frame falls in exactly one shard's selectors,
with as few selectors (gets) as the seq's last digits allow."""
import zenoh

from perception_worker.service import selectors, shard_suffixes


def test_every_frame_falls_in_exactly_one_shard():
    for n in (2, 4, 5, 10, 20):
        shards = [[zenoh.KeyExpr(s) for s in selectors("husky1", ["kitchen"], [i, n], ["cup"])[0]] for i in range(n)]
        for seq in range(0, 1200, 7):
            key = zenoh.KeyExpr(f"robots/husky1/shows/kitchen/cup/rgbd/{seq:06d}")
            hits = [sum(s.intersects(key) for s in sels) for sels in shards]
            assert hits == [int(i == seq % n) for i in range(n)], (n, seq, hits)
    # two workers: five gets each (the last digit), four workers: 25 (the last two)
    assert shard_suffixes(1, 2) == ["1", "3", "5", "7", "9"]
    assert len(shard_suffixes(0, 4)) == 25 and all(len(s) == 2 for s in shard_suffixes(0, 4))
    assert shard_suffixes(0, 3) is None and shard_suffixes(0, 1) is None
    assert selectors("husky1", None, [0, 3])[1]  # not expressible: the worker filters the seqs itself
