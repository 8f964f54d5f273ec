# mjx_attack: every command a reader needs, on CPU or on the GPU machine.
PY ?= python3
VENV ?= .venv
PIP_INSTALL = $(VENV)/bin/pip install -q
# torch for the gymnasium extra, alone and first: the CPU build (2.13.0+cpu) where pip finds its wheel locally
TORCH_CPU ?= torch==2.13.0

.PHONY: setup lint demo demo-results audit-quick test test-all policies gpu gpu-status victims-warp bench bench-quick race race-quick harden harden-quick reproduce reproduce-report reproduce-quick clean

setup: $(VENV)/.installed
$(VENV)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(PIP_INSTALL) --upgrade pip
	$(PIP_INSTALL) "$(TORCH_CPU)"
	$(PIP_INSTALL) -e ".[test]"
	touch $@

# The demo: DE against the shipped Ant policy at the CLI's default sizes (CPU: NP 8, M 8, T 300, 8 generations:
# a few minutes from a cold compilation cache; a GPU: the paper's sizes), re-scored against δ = 0 on fresh
# rollouts with a paired t-test, and the video. Each run replaces runs/demo/.
DEMO_OUT ?= runs/demo
DEMO_VIDEO_HORIZON ?= 200

demo: setup            ## attack the shipped Ant policy: its drop on fresh rollouts, p-value, video (runs/demo/)
	$(VENV)/bin/mjx-attack --video --video-horizon $(DEMO_VIDEO_HORIZON) --overwrite --out $(DEMO_OUT)

demo-results: demo     ## copy the demo's result.json and video into benchmarks/results/demo/ (to commit)
	mkdir -p benchmarks/results/demo
	cp $(DEMO_OUT)/result.json $(DEMO_OUT)/history.png benchmarks/results/demo/
	cp $(DEMO_OUT)/attack.mp4 benchmarks/results/demo/ 2>/dev/null || cp $(DEMO_OUT)/attack.gif benchmarks/results/demo/

audit-quick: setup     ## the one-command audit of the shipped Ant policy at CPU sizes (runs/audit-ant/report.md)
	$(VENV)/bin/python -m mjx_attack.audit --env ant --policy ant --preset cpu --overwrite

# Two pytest workers (a test file stays on one worker, sharing its compiled fixtures): the suite is bound by
# single-threaded XLA compilation and tracing, so each worker keeps one core busy.
TEST_WORKERS ?= 2
PYTEST = $(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

lint: setup            ## ruff, as configured in pyproject.toml (CI runs it before the tests)
	$(VENV)/bin/ruff check .

test: setup            ## the fast CPU test suite (what CI runs)
	$(PYTEST)

test-all: setup        ## every test, slow ones included
	MJX_ATTACK_SLOW=1 $(PYTEST)

victims-warp: setup    ## every shipped victim's reach-T on 1000 fresh episodes under MuJoCo Warp (CPU, 9-17 min a policy on one core: benchmarks/results/victims_in_warp/)
	for p in $$($(VENV)/bin/python -c "from mjx_attack.policies import shipped_policy_names as n; print(*n())"); do \
	  $(VENV)/bin/python -m benchmarks.impl_quality --episodes 1000 --impls warp --policies $$p \
	    --out runs/victims-warp/$$(echo $$p | tr / -) || exit 1; done

# --- GPU targets: run where `python3` already has the dependencies ---------------
policies:              ## retrain the Ant and Humanoid seed-0 victims with Brax PPO into policies/ (GPU; metadata.json records the time)
	$(PY) -m mjx_attack.train --env ant --out policies/ant/seed0
	$(PY) -m mjx_attack.train --env humanoid --out policies/humanoid/seed0

PLAN ?= queue
STATE ?= /tmp/mjx_attack_gpu_state
OUT ?= /tmp/mjx_attack_gpu_out
RESUME ?=
gpu:                   ## one time-boxed job of the GPU queue, stopped by --deadline-s (540 s by default) (PLAN=queue|bench|race|reproduce|harden), RESUME=<an earlier call's archives>
	$(PY) -m benchmarks.gpu_session --plan $(PLAN) --state $(STATE) --out $(OUT) $(if $(RESUME),--resume-from $(RESUME))

gpu-status:            ## the queue: done, next, GPU minutes per stage, targets and results, the reproduction's budget (RESUME=<archives> or STATE=<folder>)
	$(if $(wildcard $(VENV)/bin/python),$(VENV)/bin/python,$(PY)) -m benchmarks.gpu_session --plan $(PLAN) --status $(if $(RESUME),--resume-from $(RESUME),--state $(STATE))

race:                  ## the search race at the paper's sizes (GPU; MuJoCo C contestants on every core)
	$(PY) -m benchmarks.search_race

race-quick:            ## the search race at toy sizes (CPU smoke test)
	$(PY) -m benchmarks.search_race --quick --out runs/race-quick

harden:                ## the defenses and their fresh evaluation for Ant at ε = 0.3 (GPU, resumable pieces: exit 3 = again)
	$(PY) -m mjx_attack.harden --env ant --epsilon 0.3 --preset paper --out runs/harden-ant --resume

harden-quick:          ## the same at toy sizes (CPU smoke test)
	$(PY) -m mjx_attack.harden --env ant --epsilon 0.3 --preset cpu --out runs/harden-quick --resume --max-minutes 0

bench:                 ## all benchmarks at paper sizes (GPU; scaling at T = 250)
	$(PY) -m benchmarks.engine --repeats 2
	$(PY) -m benchmarks.generation
	$(PY) -m benchmarks.scaling --horizon 250
	$(PY) -m benchmarks.compaction

bench-quick:           ## the same at toy sizes (CPU smoke test)
	$(PY) -m benchmarks.engine --quick
	$(PY) -m benchmarks.generation --quick
	$(PY) -m benchmarks.scaling --quick
	$(PY) -m benchmarks.compaction --quick

reproduce:             ## the paper's experiments for both robots into benchmarks/results/reproduction (GPU, resumable: exit 3 = again; its GPU minutes: make gpu-status), then the report
	$(PY) -m mjx_attack.reproduce run --resume --out benchmarks/results/reproduction
	$(PY) -m mjx_attack.reproduce report --out benchmarks/results/reproduction

reproduce-report:      ## figures, Fig. 8 frames and report.md from committed JSON (CPU, EGL)
	$(PY) -m mjx_attack.reproduce report --out benchmarks/results/reproduction

reproduce-quick:       ## the whole pipeline at toy sizes (CPU smoke test)
	$(PY) -m mjx_attack.reproduce run --preset cpu --out runs/reproduce-quick --resume
	$(PY) -m mjx_attack.reproduce report --out runs/reproduce-quick

clean:
	rm -rf $(VENV) .pytest_cache runs
