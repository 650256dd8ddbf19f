# Fresh machine: only Python 3.11 and make are needed.
#   make run    set up .venv and run the main job (writes out/)
#   make test   set up .venv and run the test suite (notebooks included)
#   make bench  print the speed figures as JSON
#   make instructions  print instructions per simulated second (valgrind),
#               speed figures that do not drift with the host
#   make floor  print the closed loop's speed with its numerics made free:
#               the most that faster numerics alone could give here
#   make lcm-types  regenerate systems/bridge/mecanum_lcm from the .lcm files
#   make notebooks  execute every notebook in place (full versions), so that
#               the committed files carry their figures
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: setup run test test-all bench instructions floor notebooks clean lcm-types

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is required, found " + sys.version'
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[test]'
	$(VENV)/bin/python -m ipykernel install --sys-prefix --name python3 > /dev/null
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/mecanum-ftc simulate scenario1 --out out/scenario1

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/python -m pytest -q

test-all: $(STAMP)
	$(VENV)/bin/python -m pytest -q --runslow

bench: $(STAMP)
	$(VENV)/bin/mecanum-ftc bench

instructions: $(STAMP)
	$(VENV)/bin/python scripts/count_instructions.py

floor: $(STAMP)
	$(VENV)/bin/python scripts/drake_floor.py

notebooks: $(STAMP)
	$(VENV)/bin/python scripts/run_notebooks.py

clean:
	rm -rf $(VENV) out .pytest_cache

lcm-types: $(STAMP)
	$(VENV)/bin/python -m systems.bridge.generate
