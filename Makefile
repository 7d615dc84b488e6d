# Set-up is implicit: every target creates .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# MuJoCo demonstrations are shipped in mairl_jax/data/experts/; gridworld generates its own.
ENV ?= halfcheetah
ALGO ?= mairl
SEED ?= 0
# MAIRL(s,a): on HalfCheetah (cpu preset, seed 0) it reached mean-action normalized return 0.91 in 1000
# iterations where MAIRL(s) reached 0.52 in 3000 (docs/RESULTS.md); REWARD=s gives the transferable reward.
REWARD ?= s,a
SEEDS ?= 5
RUN_DIR ?= runs/$(ENV)-$(ALGO)-s$(SEED)
ARGS ?=
FAST_XLA := --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true

.PHONY: venv train test expert sweep results clean

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[mujoco,test,import]"
	touch $@

venv: $(BIN)/.installed

train: venv
	$(BIN)/python -m mairl_jax.cli --env $(ENV) --algo $(ALGO) --reward-input $(REWARD) --seed $(SEED) --run-dir $(RUN_DIR) $(ARGS)

test: venv
	# pytest exit 5 (nothing collected) is a failure here, as is any other non-zero code. Two workers: most tests
	# are single-threaded XLA compiles, which XLA's cheapest CPU optimisation level makes ~30% cheaper (their run
	# time is tiny). No test asserts wall-clock time (tests/test_no_timing.py); the learning guards' wall-clock
	# budget is a benchmark: python -m experiments.bench_guards.
	JAX_PLATFORMS=cpu XLA_FLAGS="$(FAST_XLA) $$XLA_FLAGS" $(BIN)/python -m pytest -n 2 --dist loadfile tests $(ARGS)

# brax PPO on MJX with a GPU; on a CPU-only machine PPO on native MuJoCo (same model), recorded through MJX.
expert: venv
	if $(BIN)/python -c "import jax, sys; sys.exit(jax.default_backend() != 'gpu')"; then \
	  $(BIN)/python -m experiments.train_expert --env $(ENV) $(ARGS); \
	else $(BIN)/python -m experiments.train_expert_cpu --env $(ENV) $(ARGS); fi

sweep: venv
	$(BIN)/python -m mairl_jax.sweep --env $(ENV) --algo $(ALGO) --seeds $(SEEDS) --run-dir runs/sweep-$(ENV)-$(ALGO) $(ARGS)

results: venv
	$(BIN)/python -m experiments.gridworld_results $(ARGS)

clean:
	rm -rf runs
