"""Run pytest on every MPI rank; rank 0 reports, the other ranks write results/pytest-rank<N>.log.

Usage: mpirun -n 2 python3 tests/mpi_pytest.py [pytest args]. The exit code is the worst over ranks.
"""

import os
import sys

import pytest
from mpi4py import MPI

comm = MPI.COMM_WORLD
if comm.rank > 0:
    os.makedirs("results", exist_ok=True)
    log = os.open(f"results/pytest-rank{comm.rank}.log", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
code = int(pytest.main([*sys.argv[1:], "-p", "no:cacheprovider", "--color=no"]))
codes = comm.allgather(code)
if comm.rank == 0 and any(c != code for c in codes):
    print(f"pytest exit codes by rank: {codes} (see results/pytest-rank*.log)", flush=True)
sys.exit(max(codes))
