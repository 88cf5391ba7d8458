"""The campaign client's batching, on its own: how many runs a task holds, its key."""

from __future__ import annotations

from campaign.client import BATCH_S, MAX_BATCH, TAIL_TASKS, batch_key, batch_size


def test_a_run_a_task_until_a_run_has_been_timed() -> None:
    assert batch_size(None, 10_000, 2) == 1
    assert batch_size(None, None, 64) == 1


def test_a_batch_holds_about_batch_s_of_runs() -> None:
    assert batch_size(0.08, 10_000, 2) == int(BATCH_S / 0.08) == 12
    assert batch_size(BATCH_S / 3, None, 2) == 3
    # Runs longer than a batch stay one a task; tiny ones are capped.
    assert batch_size(5.0, 10_000, 2) == 1
    assert batch_size(1e-4, 10**6, 2) == MAX_BATCH
    assert batch_size(0.0, 10**6, 2) == MAX_BATCH


def test_batches_shrink_towards_the_end_of_the_campaign() -> None:
    threads = 2
    tasks = TAIL_TASKS * threads
    assert batch_size(0.08, 12 * tasks, threads) == 12
    assert batch_size(0.08, 12 * tasks - 1, threads) == 11
    assert batch_size(0.08, 5 * tasks, threads) == 5
    assert batch_size(0.08, tasks - 1, threads) == 1
    assert batch_size(0.08, 0, threads) == 1
    # More threads share the tail: smaller batches sooner.
    assert batch_size(0.08, 12 * tasks, 4 * threads) == 3


def test_the_tail_leaves_no_long_batch_to_one_worker() -> None:
    """200 runs of 80 ms on 2 threads, after the first 8 single runs: at most 1 s of
    runs a task, then a ``TAIL_TASKS``-per-thread share of what is left, single runs
    last."""
    left, sizes = 200 - 8, []
    while left:
        size = min(left, batch_size(0.08, left, 2))
        sizes.append(size)
        left -= size
    assert sum(sizes) == 192
    assert max(sizes) == 12 and sizes[-6:] == [1] * 6
    assert len(sizes) < 60  # with the 8 first single runs: < 70 tasks for 200 runs


def test_a_batch_key_names_its_runs() -> None:
    assert batch_key(["ab12"]) == "rover-campaign-ab12"
    three = batch_key(["a1", "b2", "c3"])
    assert three.startswith("rover-campaign-batch-")
    assert three == batch_key(["a1", "b2", "c3"])
    # The same first run with other runs behind it (a resume): another key.
    assert three != batch_key(["a1", "b2", "d4"]) != batch_key(["a1", "b2"])
