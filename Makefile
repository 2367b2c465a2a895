# `make demo` and `make test` create .venv when it is missing and install the project.
# torch 2.13.0 is installed first: a bare `torch` requirement would pull a multi-GB CUDA build.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.ncds-drake-installed
DEMO   ?= demo_output
SHAPE  ?= Angle

.PHONY: install test test-all lint demo bench figures skill clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0 || $(PY) -m pip install --quiet 'torch>=2.2,<2.14'
	$(PY) -m pip install --quiet -e '.[dev,ray]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

test-all: $(STAMP)
	$(PY) -m pytest -q -m ''

lint: $(STAMP)
	$(VENV)/bin/ruff check ncds_drake systems tests benchmarks examples

# The LASA skill twice: the default (the certified `metric` model: contracts by construction)
# and the paper's NCDS (`--model ncds`: its realized field expands in places; certify says where).
demo: $(STAMP)
	@for model in metric ncds; do \
	  out=$(DEMO)/$(SHAPE)-$$model; \
	  $(VENV)/bin/ncds-drake train --data lasa:$(SHAPE) --model $$model --out $$out/skill.skill && \
	  $(VENV)/bin/ncds-drake evaluate $$out/skill.skill --json $$out/evaluation.json && \
	  $(VENV)/bin/ncds-drake certify $$out/skill.skill --json $$out/certificate.json && \
	  $(VENV)/bin/ncds-drake plot $$out/skill.skill --out $$out || exit 1; \
	done
	$(VENV)/bin/ncds-drake simulate --skill models/skills/angle.skill --scenario draw_lasa \
	  --html $(DEMO)/draw_lasa.html --json $(DEMO)/draw_lasa.json
	$(VENV)/bin/ncds-drake simulate --skill models/skills/pose.skill --scenario full_pose \
	  --html $(DEMO)/full_pose.html --json $(DEMO)/full_pose.json
	$(VENV)/bin/ncds-drake simulate --skill models/skills/panda_v.skill --scenario joint_space \
	  --html $(DEMO)/joint_space.html --json $(DEMO)/joint_space.json
	$(VENV)/bin/ncds-drake simulate --skill models/skills/reach.skill --scenario safety_region \
	  --html $(DEMO)/safety_region.html --json $(DEMO)/safety_region.json
	$(VENV)/bin/ncds-drake plot models/skills/lasa_target.skill --out $(DEMO)/lasa_target
	$(VENV)/bin/ncds-drake simulate --skill models/skills/vision_grasp.skill --scenario vision_grasp \
	  --html $(DEMO)/vision_grasp.html --json $(DEMO)/vision_grasp.json
	@echo "demo written to $(DEMO)/ (open $(DEMO)/draw_lasa.html, full_pose.html, joint_space.html, safety_region.html, vision_grasp.html for the replays)"

# The README's picture (docs/figures/draw_lasa.png, and a replay still with a headless Chromium).
figures: $(STAMP)
	$(PY) examples/front_figure.py

bench: $(STAMP)
	$(PY) benchmarks/bench_speed.py
	$(PY) benchmarks/bench_accuracy.py
	$(PY) benchmarks/bench_sim.py
	$(PY) benchmarks/bench_latent.py
	$(PY) benchmarks/bench_latent_sim.py
	$(PY) benchmarks/bench_safety.py
	$(PY) benchmarks/bench_conditional.py

# The bundled skills the Drake examples use: the planar Angle (the default certified model),
# and the latent pose (R³×SO(3)), reach (R³×SO(3), to a grasp pose) and Panda V (joint space)
# skills, 2-D latent spaces; the conditional ones: LASA target and shape conditioning, and the
# image-conditioned grasp and drop skills (target anchor, ε = 1: every start reaches x*(image), and the realized field contracts).
# `python -m ncds_drake.systems.generators.vision_set` regenerates their rendered set (models/demos).
skill: $(STAMP)
	$(VENV)/bin/ncds-drake train --data lasa:Angle --out models/skills/angle.skill
	$(VENV)/bin/ncds-drake train --data pose --latent-dim 2 --model metric --anchor pinned --max-time 240 --out models/skills/pose.skill
	$(VENV)/bin/ncds-drake train --data reach --latent-dim 2 --model metric --anchor pinned --max-time 240 --out models/skills/reach.skill
	$(VENV)/bin/ncds-drake train-conditional --data lasa-cond:target --anchor pinned --hidden 128,128 --subsample 8 --epochs 200 --out models/skills/lasa_target.skill
	$(VENV)/bin/ncds-drake train-conditional --data lasa-cond:shape --anchor pinned --hidden 128,128 --subsample 8 --epochs 200 --out models/skills/lasa_shape.skill
	for task in grasp drop; do $(VENV)/bin/ncds-drake train-conditional --data vision-grasp:$$task --anchor target --epsilon 1.0 \
	  --hidden 128,128 --subsample 2 --epochs 200 --patience 200 --out models/skills/vision_$$task.skill || exit 1; done
	$(VENV)/bin/ncds-drake train --data panda-v --latent-dim 2 --model metric --anchor pinned --max-time 240 --out models/skills/panda_v.skill

clean:
	rm -rf $(VENV) $(DEMO) build *.egg-info
