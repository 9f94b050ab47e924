"""Shared fixtures. The suite runs serially and under `mpirun -n 2` (see the Makefile)."""

import pytest
from mpi4py import MPI


@pytest.fixture
def comm() -> MPI.Comm:
    return MPI.COMM_WORLD


def pytest_addoption(parser):
    parser.addoption("--stress", action="store_true", default=False,
                     help="also run the stress tier (`stress` tests: wider extremes, long paths, kills; "
                          "make test-stress)")


def pytest_collection_modifyitems(config, items):
    """`serial` tests run only in the serial pass (they start subprocesses of their own); `parallel`
    tests only under mpirun (they compare a run on every rank with one on COMM_SELF: serially that
    would be a run compared with itself); `stress` tests only with --stress (make test-stress)."""
    size = MPI.COMM_WORLD.size
    skip_serial = pytest.mark.skip(reason="serial-only test (runs in the serial pass)")
    skip_parallel = pytest.mark.skip(reason="compares COMM_WORLD with COMM_SELF: runs under mpirun only")
    skip_stress = pytest.mark.skip(reason="stress tier: runs with --stress (make test-stress)")
    stress = config.getoption("--stress")
    for item in items:
        # the markers, not item.keywords: keywords hold the test's name and parameters too, so a test
        # named "..._serial_equals_parallel" or parametrised "stress" would be skipped by its name
        if item.get_closest_marker("stress") is not None and not stress:
            item.add_marker(skip_stress)
        if item.get_closest_marker("serial") is not None and size > 1:
            item.add_marker(skip_serial)
        if item.get_closest_marker("parallel") is not None and size == 1:
            item.add_marker(skip_parallel)


@pytest.fixture
def shared_tmp(tmp_path, comm):
    """A temporary directory that every rank sees (rank 0's), for outputs written collectively."""
    return comm.bcast(str(tmp_path), root=0)


@pytest.fixture(scope="module")
def module_tmp(tmp_path_factory):
    """Like shared_tmp, one per test module: for a case run that several tests read."""
    path = str(tmp_path_factory.mktemp("case")) if MPI.COMM_WORLD.rank == 0 else None
    return MPI.COMM_WORLD.bcast(path, root=0)
