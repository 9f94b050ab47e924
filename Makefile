# rockfrac_fx — every command runs inside the DOLFINx 0.9 stack through bin/fx.
FX      := bin/fx
PYTEST  := python3 -m pytest -q -p no:cacheprovider
NP      ?= 2
OUT     ?= results

# The paper's six examples (docs/design.md §11): `make <case>` runs it at the paper's mesh and steps on $(NP)
# ranks into $(OUT)/<case>; ARGS passes options, e.g. make two-horizontal-cracks ARGS="--nodes 8 14 20".
CASES   := two-horizontal-cracks two-inclined-cracks elliptical-crack hydraulic-fractures cylinder prism-crack
ARGS    ?=

.PHONY: env test test-serial test-mpi test-stress demo sneddon bar lint bench clean help $(CASES)

help:
	@echo "make env      set up the DOLFINx 0.9 stack (host, apt, or a Debian 13 root filesystem)"
	@echo "make test     run the test suite serially and on $(NP) MPI ranks"
	@echo "make test-stress  the stress tier: wider extremes, kills and restarts, 3 ranks (docs/reliability.md)"
	@echo "make demo     run the default VMIB fracture scene on $(NP) ranks (outputs in $(OUT)/demo)"
	@echo "make sneddon  pressurised penny crack vs Sneddon (verification, outputs in $(OUT)/sneddon_penny)"
	@echo "make bar      VMIB bar with a weak layer: a snap-back traced by dissipation control ($(OUT)/weak_layer_bar)"
	@echo "make <case>  a paper example at the paper's mesh (ARGS=\"--nodes ...\" to change it); cases:"
	@echo "             $(CASES)"
	@echo "make bench    run the benchmarks (results in bench/results and docs/)"
	@echo "make lint     ruff (from the host: pip install ruff)"

env:
	@bin/stack-env >/dev/null && $(FX) python3 -c "import dolfinx; print('DOLFINx', dolfinx.__version__, 'ready')"

test: env test-serial test-mpi

test-serial:
	$(FX) $(PYTEST) tests

test-mpi:
	$(FX) mpirun -n $(NP) python3 tests/mpi_pytest.py -q tests

# outside `make test`: the `stress` tests serially (random kills and restarts on 1-3 ranks, a long path on
# 3 ranks, the widest extremes), then the whole suite with them on 3 ranks (an odd partition)
test-stress: env
	$(FX) $(PYTEST) --stress tests/test_stress.py tests/test_robustness.py
	$(FX) mpirun -n 3 python3 tests/mpi_pytest.py -q --stress tests

demo: env
	$(FX) mpirun -n $(NP) python3 cases/demo_notched_tension.py --out $(OUT)/demo

sneddon: env
	$(FX) mpirun -n $(NP) python3 cases/sneddon_penny.py --cells 18 --out $(OUT)/sneddon_penny

bar: env
	$(FX) mpirun -n $(NP) python3 cases/weak_layer_bar.py --out $(OUT)/weak_layer_bar $(ARGS)

two-horizontal-cracks two-inclined-cracks elliptical-crack hydraulic-fractures: env
	$(FX) mpirun -n $(NP) python3 cases/$(subst -,_,$@).py --out $(OUT)/$(subst -,_,$@) $(ARGS)

cylinder: env
	$(FX) mpirun -n $(NP) python3 cases/heterogeneous_cylinder.py --out $(OUT)/heterogeneous_cylinder $(ARGS)

prism-crack: env
	$(FX) mpirun -n $(NP) python3 cases/prism_circular_crack.py --out $(OUT)/prism_circular_crack $(ARGS)

lint:
	ruff check .

bench: env
	$(FX) python3 bench/sphere_rules.py
	$(FX) python3 bench/vmib_assembly.py
	$(FX) python3 bench/sneddon_refinement.py
	$(FX) python3 bench/demo_tradeoffs.py
	$(FX) python3 bench/hydraulic_controls.py
	$(FX) python3 bench/path_following.py
	$(FX) python3 bench/mesh_objectivity.py
	$(FX) python3 bench/crack_band_peaks.py
	$(FX) python3 bench/fault_plane.py
	$(FX) python3 bench/hydraulic_paper.py --budget 900
	$(FX) python3 bench/paper_cases.py
	$(FX) python3 bench/cylinder_meshes.py
	$(FX) python3 bench/event_knobs.py
	$(FX) python3 bench/linear_solvers.py
	$(FX) python3 bench/mumps_options.py
	$(FX) python3 bench/pc_lag.py
	$(FX) python3 bench/profile_phases.py
	$(FX) python3 bench/summary.py

clean:
	rm -rf $(OUT) .pytest_cache .ruff_cache
