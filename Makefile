# `make demo` and `make test` create .venv when it is missing and install the project.
# torch 2.13.0 is installed first: a bare `torch` requirement would pull a multi-GB CUDA build.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.ncds-drake-installed
DEMO   ?= demo_output
SHAPE  ?= Angle

.PHONY: install test test-all demo bench skill clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0 || $(PY) -m pip install --quiet 'torch>=2.2,<2.14'
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

test-all: $(STAMP)
	$(PY) -m pytest -q -m ''

# The default LASA skill twice: the default `target` anchor (provably reaches the target)
# and the paper's `learned` anchor (more flexible, no such guarantee); see README.
demo: $(STAMP)
	@for anchor in target learned; do \
	  out=$(DEMO)/$(SHAPE)-$$anchor; \
	  $(VENV)/bin/ncds-drake train --data lasa:$(SHAPE) --anchor $$anchor --out $$out/skill.skill && \
	  $(VENV)/bin/ncds-drake evaluate $$out/skill.skill --json $$out/evaluation.json && \
	  $(VENV)/bin/ncds-drake certify $$out/skill.skill --json $$out/certificate.json && \
	  $(VENV)/bin/ncds-drake plot $$out/skill.skill --out $$out || exit 1; \
	done
	$(VENV)/bin/ncds-drake simulate --skill models/skills/angle.skill --scenario draw_lasa \
	  --html $(DEMO)/draw_lasa.html --json $(DEMO)/draw_lasa.json
	@echo "demo written to $(DEMO)/ (open $(DEMO)/draw_lasa.html in a browser for the replay)"

bench: $(STAMP)
	$(PY) benchmarks/bench_speed.py
	$(PY) benchmarks/bench_accuracy.py
	$(PY) benchmarks/bench_sim.py

# The bundled default skill that the Drake examples use (pinned anchor: exact target).
skill: $(STAMP)
	$(VENV)/bin/ncds-drake train --data lasa:Angle --anchor pinned --out models/skills/angle.skill

clean:
	rm -rf $(VENV) $(DEMO) build *.egg-info
