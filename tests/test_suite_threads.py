"""The suite's share of the cores (tests/conftest.py share_the_cores): under `pytest -n N` each worker's torch pool,
and every process it starts, gets cores / N threads."""

from __future__ import annotations

import os

from conftest import share_the_cores


def test_each_of_n_workers_gets_its_share_of_the_cores():
    env = {"PYTEST_XDIST_WORKER_COUNT": "2"}
    assert share_the_cores(env, cpus=2) == 1 and env["OMP_NUM_THREADS"] == "1"
    env = {"PYTEST_XDIST_WORKER_COUNT": "4"}
    assert share_the_cores(env, cpus=16) == 4 and env["OMP_NUM_THREADS"] == "4"
    env = {"PYTEST_XDIST_WORKER_COUNT": "4"}
    assert share_the_cores(env, cpus=2) == 1 and env["OMP_NUM_THREADS"] == "1"  # never 0


def test_one_process_or_a_value_the_caller_set_is_left_alone():
    for env in ({}, {"PYTEST_XDIST_WORKER_COUNT": "1"}, {"PYTEST_XDIST_WORKER_COUNT": ""}):
        assert share_the_cores(env, cpus=2) is None and "OMP_NUM_THREADS" not in env
    env = {"PYTEST_XDIST_WORKER_COUNT": "2", "OMP_NUM_THREADS": "3"}
    assert share_the_cores(env, cpus=2) is None and env["OMP_NUM_THREADS"] == "3"


def test_this_worker_runs_torch_with_its_share():
    import torch

    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if "OMP_NUM_THREADS" in os.environ:
        assert torch.get_num_threads() == int(os.environ["OMP_NUM_THREADS"])
    assert workers < 2 or "OMP_NUM_THREADS" in os.environ
