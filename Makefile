# Two entry points: `make demo` and `make test`. Each builds .venv on first use.
# `make test-learning` runs the learning, reproduction and kill-and-resume checks.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-learning coverage bench docs test-lowest-pins clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/eahrl demo --out demo_out

# Two pytest workers, one test file each: the suite is bound by XLA compilation, which is
# single-threaded, so two processes use both cores.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q -n 2 --dist loadfile

# The checks that train: every algorithm's learning smoke, the smoke reproduction (locally and
# through Ray), SIGKILL and resume of a hierarchical run, the fast blocks, vmapped seeds.
test-learning: $(STAMP)
	$(BIN)/pytest -q -n 2 --dist loadfile -m learning

# Line coverage of src/eahrl by both tiers together (the pytest processes only).
coverage: $(STAMP)
	$(BIN)/pytest -q -n 2 --dist loadfile --cov=eahrl --cov-report=term:skip-covered
	$(BIN)/pytest -q -n 2 --dist loadfile -m learning --cov=eahrl --cov-append \
		--cov-report=term:skip-covered

bench: $(STAMP)
	$(BIN)/eahrl bench env --json

# The documentation site (mkdocs.yml) into site/, every warning an error; the docs extra is
# installed into .venv on first use.
DOCS_STAMP := $(VENV)/.docs-installed
$(DOCS_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e ".[docs]"
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

# The lowest versions pyproject.toml allows, in a fresh venv under /tmp (downloads packages;
# not part of `make test`).
test-lowest-pins:
	bash .ci/lowest_pins.sh

clean:
	rm -rf $(VENV) demo_out site
