# spiced: the two set-up commands on a fresh machine are `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_DIR ?= runs/demo

.PHONY: install test test-slow demo bench clean reproduce-paper

install: $(STAMP)

# constraints.txt pins every package to the versions the golden behaviour values were recorded with.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -c constraints.txt -e '.[dev,gym]'
	# [sb3] without its dependencies: they are installed, and pip would replace the CPU torch.
	$(BIN)/pip install --quiet --no-deps -c constraints.txt stable-baselines3
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q -n 2 --no-loadscope-reorder --durations=15

# The tests marked slow (minutes each: long trainings, kills and resumes, multi-node clusters).
test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow -n 2 --no-loadscope-reorder --durations=15

demo: $(STAMP)
	rm -rf $(DEMO_DIR)
	mkdir -p $(DEMO_DIR)
	$(BIN)/spiced data generate $(DEMO_DIR)/scenarios --n 120 --seed 0
	$(BIN)/spiced data info $(DEMO_DIR)/scenarios
	$(BIN)/spiced data render $(DEMO_DIR)/scenarios --index 0 --out $(DEMO_DIR)/scenario.png
	$(BIN)/spiced sweep human-data-scaling $(DEMO_DIR)/scenarios --scale smoke \
		--out $(DEMO_DIR)/sweep --tracking-uri $(DEMO_DIR)/mlflow.db
	$(BIN)/spiced report tables $(DEMO_DIR)/sweep --out $(DEMO_DIR)/report \
		--tracking-uri $(DEMO_DIR)/mlflow.db
	$(BIN)/spiced report figures $(DEMO_DIR)/sweep --out $(DEMO_DIR)/report \
		--tracking-uri $(DEMO_DIR)/mlflow.db
	cat $(DEMO_DIR)/report/tables.md
	@echo "demo done: outputs in $(DEMO_DIR) (picture scenario.png, sweep in sweep/, tables and figures in report/, MLflow runs in mlflow.db: the sweep's parent run holds the tables and figures under report/)"

# make reproduce-paper SCALE=smoke|small|paper [STORE=...] [STORAGE=URI]: the paper's grids at that scale in one
# sweep directory (shared stages run once), then tables and figures with an index. SCALE=paper
# needs STORE (real scenes) and RAY_ADDRESS (a cluster); without RAY_ADDRESS it prints the plan.
SCALE ?= smoke
REPRO_DIR := runs/reproduce-$(SCALE)
REPRO_SCENES_smoke := 120
REPRO_SCENES_small := 2000
REPRO_GRIDS_smoke := human-data-scaling map-scaling single-vs-multi kl-coef
REPRO_GRIDS_small := human-data-scaling map-scaling single-vs-multi kl-coef
# Seeds per cell: the human-data and map grids get REPRO_SEEDS, the other two REPRO_SEEDS_MORE
# (sweeps/paper.py says why); they run in this order, so the main grids finish first.
REPRO_SEEDS_smoke := 1
REPRO_SEEDS_small := 3
REPRO_SEEDS_paper := 1
REPRO_SEEDS_MORE_smoke := 1
REPRO_SEEDS_MORE_small := 2
REPRO_SEEDS_MORE_paper := 1
REPRO_GRIDS_paper := human-data-scaling map-scaling single-vs-multi kl-coef
REPRO_STORE = $(if $(STORE),$(STORE),$(REPRO_DIR)/scenarios)
REPRO_ADDRESS = $(if $(RAY_ADDRESS),--address $(RAY_ADDRESS),)
# STORAGE=URI: the sweep's record of truth (README: Sweeps that outlive their machine); the
# sweep directory is then its working copy, and the reports read from storage.
REPRO_STORAGE = $(if $(STORAGE),--storage $(STORAGE),)
REPRO_SOURCE = $(if $(STORAGE),--storage $(STORAGE),$(REPRO_DIR)/sweep)

reproduce-paper: $(STAMP)
	@case "$(SCALE)" in smoke|small|paper) ;; *) echo "error: SCALE must be smoke, small or paper, got '$(SCALE)'" >&2; exit 1;; esac
	@if [ "$(SCALE)" = paper ] && [ -z "$(STORE)" ]; then echo "error: SCALE=paper needs STORE=... (real scenes)" >&2; exit 1; fi
	mkdir -p $(REPRO_DIR)
	@if [ -z "$(STORE)" ] && [ ! -e $(REPRO_DIR)/scenarios ]; then \
		echo "$(BIN)/spiced data generate $(REPRO_DIR)/scenarios --n $(REPRO_SCENES_$(SCALE)) --seed 0"; \
		$(BIN)/spiced data generate $(REPRO_DIR)/scenarios --n $(REPRO_SCENES_$(SCALE)) --seed 0; fi
	@if [ "$(SCALE)" = paper ] && [ -z "$(RAY_ADDRESS)" ]; then \
		for grid in $(REPRO_GRIDS_paper); do \
			$(BIN)/spiced sweep $$grid $(REPRO_STORE) --scale paper --out $(REPRO_DIR)/sweep --add --plan || exit 1; done; \
		echo "error: SCALE=paper runs on a Ray cluster: set RAY_ADDRESS=HOST:PORT (README: Sweeps)" >&2; exit 1; fi
	for grid in $(REPRO_GRIDS_$(SCALE)); do \
		case $$grid in single-vs-multi|kl-coef) seeds=$(REPRO_SEEDS_MORE_$(SCALE));; *) seeds=$(REPRO_SEEDS_$(SCALE));; esac; \
		$(BIN)/spiced sweep $$grid $(REPRO_STORE) --scale $(SCALE) --seeds $$seeds --out $(REPRO_DIR)/sweep --add \
			--tracking-uri $(REPRO_DIR)/mlflow.db $(REPRO_ADDRESS) $(REPRO_STORAGE) || exit 1; done
	$(BIN)/spiced report tables $(REPRO_SOURCE) --out $(REPRO_DIR)/report --overwrite \
		--tracking-uri $(REPRO_DIR)/mlflow.db
	$(BIN)/spiced report tables $(REPRO_SOURCE) --format latex --out $(REPRO_DIR)/report --overwrite
	$(BIN)/spiced report figures $(REPRO_SOURCE) --out $(REPRO_DIR)/report --overwrite \
		--tracking-uri $(REPRO_DIR)/mlflow.db
	@{ echo "# spiced: reproduce-paper at scale $(SCALE)"; echo; \
	   echo "Command: \`make reproduce-paper SCALE=$(SCALE)$(if $(STORE), STORE=$(STORE),)\` at git revision $$(git rev-parse HEAD 2>/dev/null || echo unknown)."; echo; \
	   echo "- [tables (Markdown)](tables.md), [tables (LaTeX)](tables.tex)"; \
	   for png in $(REPRO_DIR)/report/*.png; do echo "- [$$(basename $$png)]($$(basename $$png))"; done; \
	   echo "- sweep directory: \`$(REPRO_DIR)/sweep\` (\`spiced sweep status\`), MLflow: \`$(REPRO_DIR)/mlflow.db\`"; \
	 } > $(REPRO_DIR)/report/index.md
	@echo "report: $(REPRO_DIR)/report/index.md"

bench: $(STAMP)
	$(BIN)/spiced bench generate --n 200 --json

clean:
	rm -rf $(VENV) runs
