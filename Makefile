# ffopt — one-command set-up on a fresh machine: `make run`, `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test test-oldest lint bench paper paper-varying browser clean clean-cache wheel

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/ffopt run configs/paper.yaml

# the suite in parallel (pytest-xdist), one test file per worker at a time so that a file's
# fixtures are built once; TEST_WORKERS=0 runs it in one process
TEST_WORKERS ?= auto
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# Debian's Chromium, for the test that opens report.html in a real headless browser (driven by
# Playwright from the dev extra); needs root and apt.  Without it that test is skipped and the
# page is validated with an HTML parser only.  .ci/run calls this.
browser:
	@if command -v chromium >/dev/null 2>&1; then echo "chromium: $$(command -v chromium)"; \
	elif command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
	        >/dev/null && echo "chromium installed") \
	    || echo "chromium not installed: the report page is parsed, not rendered"; \
	else echo "no apt-get as root: the report page is parsed, not rendered"; fi

# The wheel, with the machine code of every shipped example compiled for x86-64-v3 (AVX2, FMA)
# in a copy of the project (ffopt/kernel/shipped.py): a first run after `pip install` loads it
# instead of compiling.  90-120 s.
wheel: $(STAMP)
	$(BIN)/python -m ffopt.kernel.shipped wheel --dist dist

# The suite on the oldest releases pyproject.toml admits (.ci/oldest.txt), in a venv of its own
# (.venv-oldest); about 3 min to install, then the suite.  Not part of CI (it doubles its time):
# run it when a lower bound or a use of a dependency's newer API changes.
OLDEST := .venv-oldest
test-oldest:
	$(PYTHON) -m venv $(OLDEST)
	$(OLDEST)/bin/python -m pip install --quiet --upgrade pip
	$(OLDEST)/bin/python -m pip install --quiet -c .ci/oldest.txt -e ".[dev]"
	$(OLDEST)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check ffopt tests benchmarks examples conftest.py
	$(BIN)/ruff format --check ffopt tests benchmarks examples conftest.py

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_run.py
	$(BIN)/python benchmarks/bench_kernel.py
	$(BIN)/python benchmarks/bench_sweep.py
	$(BIN)/python benchmarks/bench_throughput.py

# The paper's Figs. 4 and 5 and its bias claim, the cure by instrumental variables and the
# efficient estimate by output error: four runs, four sweeps (batch LS, online RLS, batch IV,
# batch OE: their comparison against the Cramer-Rao bound), one report; then a flexible plant (eq. 36) with
# a basis that does not span it: two runs, a sweep, a report in runs/paper/flexible/.
# Regenerates runs/paper/ (its previous contents are replaced: --force).
PAPER_DIR := runs/paper
SWEEP_LEVELS := 1e-15:1e-12:7
paper: $(STAMP)
	mkdir -p $(PAPER_DIR)
	$(BIN)/ffopt run configs/paper.yaml -q --force -o $(PAPER_DIR)/online-noise-free.h5 \
	    --set name=online-noise-free
	$(BIN)/ffopt run configs/paper_online_noisy.yaml -q --force -o $(PAPER_DIR)/online-noisy.h5
	$(BIN)/ffopt run configs/paper_batch_noisy.yaml -q --force -o $(PAPER_DIR)/batch-noisy.h5
	$(BIN)/ffopt run configs/paper_online_iv.yaml -q --force -o $(PAPER_DIR)/online-iv-noisy.h5
	$(BIN)/ffopt sweep noise configs/paper_bias_sweep.yaml --levels $(SWEEP_LEVELS) \
	    --realizations 400 -q --force -o $(PAPER_DIR)/sweep-batch.h5
	$(BIN)/ffopt sweep noise configs/paper_online_noisy.yaml --levels $(SWEEP_LEVELS) \
	    --realizations 400 -q --force -o $(PAPER_DIR)/sweep-online.h5 --set name=bias-sweep-online
	$(BIN)/ffopt sweep noise configs/paper_iv_sweep.yaml --levels $(SWEEP_LEVELS) \
	    --realizations 400 -q --force -o $(PAPER_DIR)/sweep-batch-iv.h5
	$(BIN)/ffopt sweep noise configs/paper_iv_sweep.yaml --levels $(SWEEP_LEVELS) \
	    --realizations 400 -q --force -o $(PAPER_DIR)/sweep-batch-oe.h5 \
	    --set name=bias-sweep-batch-oe --set estimator.method=oe
	$(BIN)/ffopt report $(PAPER_DIR)/online-noise-free.h5 $(PAPER_DIR)/online-noisy.h5 \
	    $(PAPER_DIR)/batch-noisy.h5 $(PAPER_DIR)/online-iv-noisy.h5 $(PAPER_DIR)/sweep-batch.h5 \
	    $(PAPER_DIR)/sweep-online.h5 $(PAPER_DIR)/sweep-batch-iv.h5 \
	    $(PAPER_DIR)/sweep-batch-oe.h5 --out $(PAPER_DIR) --force
	$(BIN)/ffopt run configs/flexible.yaml -q --force -o $(PAPER_DIR)/flexible.h5
	$(BIN)/ffopt run configs/flexible.yaml -q --force -o $(PAPER_DIR)/flexible-acceleration.h5 \
	    --set name=flexible-acceleration --set 'feedforward.basis=[acceleration]' \
	    --set 'feedforward.theta_init=[0.0]'
	$(BIN)/ffopt sweep noise configs/flexible.yaml --levels $(SWEEP_LEVELS) --realizations 200 \
	    -q --force -o $(PAPER_DIR)/sweep-flexible.h5 --set name=sweep-flexible
	$(BIN)/ffopt report $(PAPER_DIR)/flexible.h5 $(PAPER_DIR)/sweep-flexible.h5 \
	    --out $(PAPER_DIR)/flexible --force
	$(BIN)/ffopt run configs/wafer_stage.yaml -q --force -o $(PAPER_DIR)/wafer-stage-ls.h5 \
	    --set name=wafer-stage-ls
	$(BIN)/ffopt run configs/wafer_stage.yaml -q --force -o $(PAPER_DIR)/wafer-stage-iv.h5 \
	    --set name=wafer-stage-iv --set estimator.method=iv
	$(BIN)/ffopt report $(PAPER_DIR)/wafer-stage-ls.h5 $(PAPER_DIR)/wafer-stage-iv.h5 \
	    --out $(PAPER_DIR)/wafer-stage --force
	$(MAKE) paper-varying

# A parameter-varying plant (the paper's last claim): the mass goes from 2 to 2.5 kg at task 5;
# online vs batch vs online output error, forgetting through dwells with and without
# conditional updating, and a sweep over lambda (tracking after the change against noise-induced spread).
VARYING_DIR := $(PAPER_DIR)/varying
paper-varying: $(STAMP)
	mkdir -p $(VARYING_DIR)
	$(BIN)/ffopt run configs/paper_mass_change.yaml -q --force -o $(VARYING_DIR)/online.h5 \
	    --set name=online-moving
	$(BIN)/ffopt run configs/paper_mass_change.yaml -q --force -o $(VARYING_DIR)/batch.h5 \
	    --set name=batch --set 'estimator={mode: batch}'
	$(BIN)/ffopt run configs/paper_mass_change.yaml -q --force -o $(VARYING_DIR)/online-always.h5 \
	    --set name=online-always --set estimator.update=always
	$(BIN)/ffopt run configs/paper_mass_change.yaml -q --force -o $(VARYING_DIR)/online-oe.h5 \
	    --set name=online-oe --set 'estimator={mode: online, method: oe, forgetting: 0.99}'
	$(BIN)/ffopt sweep param estimator.forgetting configs/paper_mass_change.yaml \
	    --values 0.95,0.97,0.98,0.99,0.995,0.999 --realizations 200 -q --force \
	    -o $(VARYING_DIR)/sweep-forgetting.h5
	$(BIN)/ffopt report $(VARYING_DIR)/online.h5 $(VARYING_DIR)/batch.h5 \
	    $(VARYING_DIR)/online-oe.h5 $(VARYING_DIR)/sweep-forgetting.h5 --out $(VARYING_DIR) \
	    --force
	$(BIN)/ffopt report $(VARYING_DIR)/online.h5 $(VARYING_DIR)/online-always.h5 \
	    --out $(VARYING_DIR)/dwell --force

clean-cache:
	find ffopt benchmarks -name '*.nbi' -delete -o -name '*.nbc' -delete \
	    -o -name 'ffopt-symbols-*' -delete -o -name 'ffopt-numba-runtime-*' -delete
	rm -f ffopt/__pycache__/compiled-sources.sha256

clean: clean-cache
	rm -rf $(VENV) $(OLDEST) .pytest_cache
