# The two set-up commands of the README: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: run test lint docs bench results clean check-lerobot check-metaworld mutate

# the pinned versions of constraints.txt (scripts/update_constraints.sh refreshes them);
# `make install CONSTRAINTS=` takes the newest releases instead
CONSTRAINTS ?= constraints.txt

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) -e '.[test]'
	# the compiled kernels, built once (needs a C compiler): the arms' control loop for the
	# installed MuJoCo, and perception's inner loops
	$(BIN)/python -c 'from keyframe_lfd.sim import _kernel; _kernel.main()'
	$(BIN)/python -c 'from keyframe_lfd.perception import _kernel; _kernel.main()'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/keyframe-lfd improve --skill close-box --out runs/make-run $(if $(wildcard runs/make-run/state.json),--resume,)

# the suite on every core (pytest-xdist); `make test TEST_WORKERS=0` runs it in this process
TEST_WORKERS ?= auto

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS)

# The documentation site (mkdocs.yml, pages in docs/site/): built in strict mode into site/, so a
# broken link, a missing reference or a docstring that does not parse fails it; open
# site/index.html. NO_MKDOCS_2_WARNING silences Material's end-of-life notice
# (docs/decisions/docs.md).
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

# Mutation testing (not part of `make test`): mutmut plants one bug at a time in each module the
# results rest on and runs the tests that mirror it; prints each module's score and writes
# docs/mutation/README.md. `make mutate MODULES="layout metrics"` runs some; reruns are incremental.
MUTATE_STAMP := $(VENV)/.installed-mutate
MODULES ?=

$(MUTATE_STAMP): $(STAMP)
	$(BIN)/pip install $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) -e '.[test,mutate]'
	touch $(MUTATE_STAMP)

mutate: $(MUTATE_STAMP)
	$(BIN)/python scripts/mutate.py --constants $(MODULES)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks lab scripts docs/hooks.py
	$(BIN)/ruff format --check src tests benchmarks lab scripts docs/hooks.py

# Rerun the published experiments (hours: see the script) and refresh docs/results/.
results: $(STAMP)
	bash scripts/reproduce_results.sh

# Each benchmark prints its figures, ratios measured side by side in one process against a
# physical limit or a peer, beside their targets (FIGURE lines) and appends them to
# benchmarks/results.jsonl; collect_results.py writes them into benchmarks/results.json with the
# machine they ran on. (bench_control.py measures the arms, not speed: run it by hand. The
# investigations behind docs/decisions/, the *_dev.py scripts among them, are in lab/.)
BENCHES := "bench_sim.py" "bench_sim.py --robot" "bench_perception.py" "bench_hmm.py" \
	"bench_scaling.py" "bench_experiment.py" "bench_headline.py"

bench: $(STAMP)
	rm -f benchmarks/results.jsonl
	for b in $(BENCHES); do \
		(cd benchmarks && BENCH_RESULTS=results.jsonl $(abspath $(BIN))/python $$b) || exit 1; done
	$(BIN)/python benchmarks/collect_results.py benchmarks/results.jsonl benchmarks/results.json
	rm -f benchmarks/results.jsonl

# Open an export with LeRobot's own LeRobotDataset (not part of `make test`): its own venv, since
# LeRobot needs Python >= 3.12 and torch (a CUDA build from the package index, several GB).
# the first Python >= 3.12 found (pyenv's shims answer only for the selected version)
LEROBOT_PYTHON ?= $(shell for p in python3.12 $(HOME)/.pyenv/versions/3.12*/bin/python3 python3.13; do \
	$$p -c 'import sys; assert sys.version_info >= (3, 12)' 2>/dev/null && { echo $$p; break; }; done)
LEROBOT_VENV := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed

# the pinned versions of constraints-lerobot.txt (scripts/update_constraints.sh --lerobot)
LEROBOT_CONSTRAINTS ?= constraints-lerobot.txt

$(LEROBOT_STAMP): pyproject.toml $(LEROBOT_CONSTRAINTS)
	@test -n "$(LEROBOT_PYTHON)" || { echo "check-lerobot needs Python >= 3.12 (set LEROBOT_PYTHON)"; exit 1; }
	$(LEROBOT_PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install --upgrade pip
	$(LEROBOT_VENV)/bin/pip install $(if $(LEROBOT_CONSTRAINTS),-c $(LEROBOT_CONSTRAINTS)) -e '.[lerobot]'
	touch $(LEROBOT_STAMP)

check-lerobot: $(LEROBOT_STAMP)
	$(LEROBOT_VENV)/bin/python scripts/check_lerobot.py

# Meta-World's tasks (not part of `make test`): its own venv, since metaworld 3.1.1 pins
# mujoco 3.3.0; installed from the package index. The check runs every task with a scripted
# policy by name and a short self-improvement run (scripts/check_metaworld.py).
METAWORLD_PYTHON ?= $(PYTHON)
METAWORLD_VENV := .venv-metaworld
METAWORLD_STAMP := $(METAWORLD_VENV)/.installed

$(METAWORLD_STAMP): pyproject.toml
	$(METAWORLD_PYTHON) -m venv $(METAWORLD_VENV)
	$(METAWORLD_VENV)/bin/pip install --upgrade pip
	$(METAWORLD_VENV)/bin/pip install -e '.[metaworld]'
	touch $(METAWORLD_STAMP)

check-metaworld: $(METAWORLD_STAMP)
	$(METAWORLD_VENV)/bin/python scripts/check_metaworld.py

clean:
	rm -rf $(VENV) $(LEROBOT_VENV) $(METAWORLD_VENV) build site *.egg-info src/*.egg-info
