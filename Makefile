# Two commands for a newcomer: `make demo` (the whole pipeline on the embedded demo data) and
# `make test` (the test suite). Both install the system packages they need (.ci/system-packages: as root or
# with sudo, else it stops with the exact apt-get command), then create ./.venv and install mov3d from this checkout.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
WORK   ?= mov3d-work
DEMO_TASKS = reach-v3,button-press-v3

.PHONY: demo test test-slow test-all install install-test install-robosuite system clean docs exp-demos exp-corpus exp-pretrain-geolink exp-pretrain-mae exp-rvt \
        exp-scratch exp-mae exp-geolink exp-controls exp-blank exp-results exp-all exp-pilot

compile_site = $(BIN)/python -m compileall -q -j 0 "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" > /dev/null || true

system:
	@PYTHON=$(PYTHON) bash .ci/system-packages

# What the demo and the experiments need (mov3d with the robot extra); the tests add pytest and Ray on top
# (`install-test`), so `make demo` does not wait for Ray's install.
$(BIN)/.mov3d-installed: pyproject.toml client/pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# the CPU build, from the local wheel: a bare `torch` would pull a multi-GB CUDA build. pip byte-compiles on
	# one core; compileall does the same on every core (a file that does not compile is left to import time, as
	# pip leaves it)
	$(BIN)/python -m pip install --quiet --no-compile torch==2.13.0
	$(BIN)/python -m pip install --quiet --no-compile -e ./client -e '.[robot,lerobot]'
	$(compile_site)
	touch $@

# robosuite (`--sim robosuite`): its other needs from the extra, robosuite itself without its dependencies (it pins
# mink==0.0.5, the GR1 humanoid's IK, which needs numpy < 2: mov3d.sim.robosuite)
$(BIN)/.mov3d-robosuite-installed: $(BIN)/.mov3d-installed
	$(BIN)/python -m pip install --quiet --no-compile -e ./client -e '.[robot,lerobot,robosuite]'
	$(BIN)/python -m pip install --quiet --no-compile --no-deps robosuite==1.5.2
	touch $@

$(BIN)/.mov3d-test-installed: $(BIN)/.mov3d-installed  # robosuite's too, in the same pip run
	$(BIN)/python -m pip install --quiet --no-compile -e ./client -e '.[test,ray,robot,lerobot,robosuite]'
	$(BIN)/python -m pip install --quiet --no-compile --no-deps robosuite==1.5.2
	$(compile_site)
	touch $(BIN)/.mov3d-robosuite-installed $@

install-robosuite: system $(BIN)/.mov3d-robosuite-installed

install: system $(BIN)/.mov3d-installed

install-test: system $(BIN)/.mov3d-test-installed

# The demo's stages run one at a time, so each uses every core (its finetune: 43 s with 2 threads, 80 s with 1, on
# an idle 2-core machine). On a machine other jobs load, torch's threads fight for the cores (pretrain and finetune
# ran 3x slower with 2 than with 1 on a loaded 2-core machine): `OMP_NUM_THREADS=1 make demo` there. The
# experiments below run one process per core, one thread each (`OMP_NUM_THREADS=1 make -j2 ...`).
demo: export OMP_NUM_THREADS ?= $(shell nproc)

# Every command after `build demo` runs with the work directory's defaults (WORK/build.json): the demo's tiny
# pretraining and finetuning recipes, WORK/demos, the newest finetune run. A second `make demo` skips every
# finished stage (only eval and stats run again).
demo: install
	$(BIN)/mov3d build demo --work $(WORK)
	$(BIN)/mov3d train pretrain --work $(WORK)
	$(BIN)/mov3d demos generate --work $(WORK) --tasks $(DEMO_TASKS) --episodes 4
	$(BIN)/mov3d train finetune --work $(WORK) --encoder $(WORK)/runs/pretrain-tiny/encoder.safetensors \
	    --out $(WORK)/runs/finetune-tiny
	$(BIN)/mov3d eval --work $(WORK) --episodes 4
	$(BIN)/mov3d stats --work $(WORK)

# `make test`: every test but the longer end-to-end ones (marked slow: `make test-slow`); CI (.ci/run) runs both,
# `make test-all` runs both here.
test: install-test
	$(BIN)/python -m pytest -q -m 'not gpu and not slow'

test-slow: install-test
	$(BIN)/python -m pytest -q -m 'slow and not gpu'

test-all: test test-slow

# LeRobot 0.6.1 in a venv of its own (.venv-lerobot): it needs Python >= 3.12 and torch < 2.12, mov3d's venv has
# Python 3.11 and torch 2.13. pip takes lerobot's torch 2.11 from the registry (a CUDA build, ~5 GB, ~4 min; it runs
# on the CPU); torchcodec is removed (its library does not load here, and LeRobot falls back to PyAV). Built once:
# `make test-lerobot` (mov3d's LeRobotDatasets loaded by lerobot: tests/lerobot_check.py), `make lerobot-fixtures`
# (the datasets of lerobot's own writer the tests read: tests/lerobot_fixtures.py), the peers of docs/results.md.
LEROBOT_VENV  ?= .venv-lerobot
# The first Python >= 3.12 that runs: pyenv's installed versions, then the PATH's (a pyenv shim for a version that is
# not the active one is on the PATH but does not run, so each candidate is tried).
LEROBOT_PY    ?= $(shell for p in $$(ls -d $$(pyenv root 2>/dev/null || echo $$HOME/.pyenv)/versions/3.1[2-9]*/bin/python3.1[2-9] \
                   2>/dev/null) $$(command -v python3.13 python3.12 2>/dev/null); do \
                   $$p -c 'import sys; assert sys.version_info >= (3, 12)' 2>/dev/null && { echo $$p; break; }; done)
LEROBOT_BIN   := $(LEROBOT_VENV)/bin
$(LEROBOT_BIN)/.lerobot-installed:
	@test -n "$(LEROBOT_PY)" || { echo "error: lerobot 0.6.1 needs Python >= 3.12: install one (pyenv install 3.12) or pass LEROBOT_PY=/path/to/python3.12" >&2; exit 1; }
	$(LEROBOT_PY) -m venv $(LEROBOT_VENV)
	$(LEROBOT_BIN)/python -m pip install --quiet 'lerobot[dataset,training,diffusion]==0.6.1' scipy
	$(LEROBOT_BIN)/python -m pip uninstall --quiet -y torchcodec
	touch $@
.PHONY: lerobot test-lerobot lerobot-fixtures
lerobot: $(LEROBOT_BIN)/.lerobot-installed
lerobot-fixtures: $(LEROBOT_BIN)/.lerobot-installed
	$(LEROBOT_BIN)/python tests/lerobot_fixtures.py tests/data/lerobot
test-lerobot: install-robosuite $(LEROBOT_BIN)/.lerobot-installed
	rm -rf $(WORK)/lerobot-check
	$(BIN)/mov3d demos generate --sim robosuite --tasks LiftBar --episodes 2 --out $(WORK)/lerobot-check/D \
	    --as-lerobot $(WORK)/lerobot-check/L
	$(BIN)/mov3d demos generate --sim metaworld --tasks reach-v3 --episodes 2 --out $(WORK)/lerobot-check/MD \
	    --as-lerobot $(WORK)/lerobot-check/ML
	$(LEROBOT_BIN)/python tests/lerobot_check.py $(WORK)/lerobot-check/L $(WORK)/lerobot-check/ML
	# the lerobot policy kind end to end: LeRobot's ACT trained 2 steps by lerobot-train on an RGB-only export, then
	# evaluated by mov3d eval through its worker (its results.json entry names the policy, its weights and its cost)
	$(BIN)/mov3d demos generate --sim robosuite --tasks LiftBar --episodes 2 --out $(WORK)/lerobot-check/D \
	    --as-lerobot $(WORK)/lerobot-check/L32 --lerobot-cameras agentview --lerobot-size 32 --no-lerobot-depth
	$(BIN)/mov3d train lerobot --dataset $(WORK)/lerobot-check/L32 --out $(WORK)/lerobot-check/act --policy act \
	    --steps 2 --save-freq 2 --log-freq 1
	$(BIN)/mov3d eval --sim robosuite --tasks LiftBar --policy lerobot:$(WORK)/lerobot-check/act --episodes 1 \
	    --first-episode 25 --no-baselines --out $(WORK)/lerobot-check/eval
	$(BIN)/python -c 'import json, sys; p = json.load(open(sys.argv[1]))["policies"][0]; \
	    assert p["lerobot_policy"] == "act" and len(p["weights_sha256"]) == 64 and p["train_cpu_s"] > 0 \
	    and p["horizon_steps"]["LiftBar"] > 0 and p["act_ms_per_call"] > 0 \
	    and 0 < p["act_calls_per_episode"] <= p["horizon_steps"]["LiftBar"], p; \
	    print("lerobot policy kind: trained, evaluated, recorded")' \
	    $(WORK)/lerobot-check/eval/results.json

docs: install
	$(BIN)/python -m mov3d.docs_cli > docs/cli.md

clean:
	rm -rf $(WORK)

# ---------------------------------------------------------------------------------------------------------
# The policy experiment of docs/results.md. Four conditions x EXP_SEEDS paired training seeds (seed s: the same
# initialisation of the shared policy, batch order and augmentation in every condition), each evaluated on the same
# EXP_EPISODES seeded episodes per task. Every run and every evaluation is a file target, so
# `OMP_NUM_THREADS=1 make -j2 exp-all` keeps both cores busy, and a rerun after an interruption continues: a finished
# finetune (RUN/metrics.json) or evaluation (EVAL/results.json) is skipped, an unfinished finetune resumes from its
# checkpoint. Runs are ordered seed by seed, so an interrupted experiment already holds whole paired seeds.
# The experiment behind docs/results.md lives in experiments/policy: its small outputs (every run's metrics.json
# and config, every evaluation's results.json/csv/md, the two pretrained encoders) are committed, its large ones
# (demonstrations, corpus, checkpoints, policy weights) are not (.gitignore) — except, force-added while a run
# is under way (and removed once done), the weights of runs whose evaluations are still to run. An output counts as finished by existing (an evaluation depends on
# its run order-only), because a fresh clone gives committed files checkout times, not build order; so
# `make exp-all` in a clone continues the committed experiment and reruns nothing it holds.
EXP          ?= experiments/policy
EXP_TASKS    ?= button-press-wall-v3,handle-press-side-v3,reach-wall-v3,button-press-v3
EXP_SEEDS    ?= 0 1 2 3 4 5 6 7
EXP_EPISODES ?= 25
EXP_FT       ?= finetune_metaworld_cpu
EXP_FT_SET   ?=
# both encoders at the policy's resolution (224 px, 14 x 14 patches of 16 px), same corpus, same steps
EXP_PT_SET   ?= --set model.img_size=224 --set model.topk=8
EXP_BEST     ?= geolink
EXP_BLANK_SEEDS ?= $(wordlist 1,3,$(EXP_SEEDS))
EXP_CONDS     = rvt scratch mae geolink
exp_encoder_rvt     = none
exp_encoder_scratch = scratch:$(EXP)/runs/pt-geolink/encoder.safetensors
exp_encoder_mae     = $(EXP)/runs/pt-mae/encoder.safetensors
exp_encoder_geolink = $(EXP)/runs/pt-geolink/encoder.safetensors
EXP_RUNS      = $(foreach s,$(EXP_SEEDS),$(foreach c,$(EXP_CONDS),$(c)-s$(s)))
EXP_RUNS_BY_CONDITION = $(foreach c,$(EXP_CONDS),$(foreach s,$(EXP_SEEDS),$(c)-s$(s)))  # tables list conditions in this order
exp_evals     = $(foreach r,$(1),$(EXP)/eval/$(r)/results.json)
# $(1) tasks, $(2) episodes per task: every evaluation of the experiment runs the same seeded episodes
exp_eval      = $(BIN)/mov3d eval --sim metaworld --tasks $(1) --episodes $(2) --seed 0 --no-baselines
exp_resume    = $$(test -f $(1)/checkpoints/last.safetensors && echo --resume)
comma        := ,
empty        :=
space        := $(empty) $(empty)
exp_runs      = $(subst $(space),$(comma),$(foreach s,$(or $(2),$(EXP_SEEDS)),$(EXP)/runs/$(1)-s$(s)))
# finished runs and evaluations are kept (make would otherwise delete them as intermediate files)
.PRECIOUS: $(EXP)/runs/%/metrics.json $(EXP)/eval/%/results.json

exp-demos: $(EXP)/demos/.done
$(EXP)/demos/.done: | install  # 20 successful expert episodes per task, each its own seeded layout (seeds < 1,000,000)
	$(BIN)/mov3d demos generate --sim metaworld --tasks $(EXP_TASKS) --episodes 20 --seed 0 --out $(EXP)/demos
	$(BIN)/mov3d demos info $(EXP)/demos
	touch $@

exp-corpus: $(EXP)/corpus/.done
$(EXP)/corpus/.done: | install  # the pretraining corpus: 500 Meta-World scenes (50 tasks x 10) + procedural data, n = 32
	$(BIN)/mov3d demos scenes --out $(EXP)/scenes --per-task 10 --seed 0
	$(BIN)/mov3d ingest toscene --root $(EXP)/scenes --variant vanilla --work $(EXP)/corpus
	$(BIN)/mov3d ingest demo --n 32 --work $(EXP)/corpus
	$(BIN)/mov3d render --work $(EXP)/corpus
	touch $@

# $(1) recipe, $(2) run name
define exp_pretrain
	$(BIN)/mov3d train pretrain --config $(1) --shards $(EXP)/corpus/shards --out $(EXP)/runs/$(2) $(EXP_PT_SET) \
	    $(call exp_resume,$(EXP)/runs/$(2))
endef
exp-pretrain-geolink: $(EXP)/runs/pt-geolink/encoder.safetensors
exp-pretrain-mae: $(EXP)/runs/pt-mae/encoder.safetensors
$(EXP)/runs/pt-geolink/encoder.safetensors: | install $(EXP)/corpus/.done
	$(call exp_pretrain,pretrain_metaworld_cpu,pt-geolink)
$(EXP)/runs/pt-mae/encoder.safetensors: | install $(EXP)/corpus/.done
	$(call exp_pretrain,pretrain_metaworld_cpu_mae_star,pt-mae)

# one finetune per condition and training seed at the same budget (RUN = CONDITION-sSEED)
$(EXP)/runs/%/metrics.json: | install $(EXP)/demos/.done $(EXP)/runs/pt-geolink/encoder.safetensors \
                              $(EXP)/runs/pt-mae/encoder.safetensors
	$(BIN)/mov3d train finetune --config $(EXP_FT) --demos $(EXP)/demos --out $(EXP)/runs/$* \
	    --encoder $(exp_encoder_$(firstword $(subst -s, ,$*))) --set finetune.seed=$(lastword $(subst -s, ,$*)) \
	    $(EXP_FT_SET) $(call exp_resume,$(EXP)/runs/$*)
$(EXP)/eval/%/results.json: | install $(EXP)/runs/%/metrics.json
	$(call exp_eval,$(EXP_TASKS),$(EXP_EPISODES)) \
	    --policy $(EXP)/runs/$* --out $(EXP)/eval/$*

# A condition's next seed waits for its previous seed's evaluation (order only), so make -j interleaves the
# evaluations with the finetunes instead of running every finetune first.
exp_seed_pairs = $(join $(wordlist 1,$(words $(EXP_SEEDS)),x $(EXP_SEEDS)),$(addprefix :,$(EXP_SEEDS)))
$(foreach c,$(EXP_CONDS),$(foreach p,$(filter-out x:%,$(exp_seed_pairs)),$(eval \
  $(EXP)/runs/$(c)-s$(lastword $(subst :, ,$(p)))/metrics.json: | $(EXP)/eval/$(c)-s$(firstword $(subst :, ,$(p)))/results.json)))

exp-rvt: $(call exp_evals,$(addprefix rvt-s,$(EXP_SEEDS)))  # RVT alone: no GeoLink branch (the paper's "RVT" row)
exp-scratch: $(call exp_evals,$(addprefix scratch-s,$(EXP_SEEDS)))  # GeoLink from scratch, finetuned jointly
exp-mae: $(call exp_evals,$(addprefix mae-s,$(EXP_SEEDS)))  # MAE*-pretrained, finetuned jointly
exp-geolink: $(call exp_evals,$(addprefix geolink-s,$(EXP_SEEDS)))  # GeoLink-pretrained, finetuned jointly
exp-controls: $(EXP)/eval/controls/results.json
$(EXP)/eval/controls/results.json: | install $(EXP)/demos/.done  # expert, keyframe expert, no-op, blind
	$(call exp_eval,$(EXP_TASKS),$(EXP_EPISODES)) \
	    --policy expert,keyframe-expert,noop,open-loop:$(EXP)/demos --out $(EXP)/eval/controls
exp-blank: $(EXP)/eval/blank/results.json  # EXP_BLANK_SEEDS of EXP_BEST fed blank images (must fall to the blind plan's rate or below)
$(EXP)/eval/blank/results.json: | install $(foreach s,$(EXP_BLANK_SEEDS),$(EXP)/runs/$(EXP_BEST)-s$(s)/metrics.json)
	$(call exp_eval,$(EXP_TASKS),$(EXP_EPISODES)) --blank \
	    --policy $(call exp_runs,$(EXP_BEST),$(EXP_BLANK_SEEDS)) --out $(EXP)/eval/blank
exp-results: $(call exp_evals,$(EXP_RUNS)) exp-controls exp-blank | install  # the tables of docs/results.md
	$(BIN)/mov3d results $(call exp_evals,$(EXP_RUNS)) $(EXP)/eval/controls $(EXP)/eval/blank --out $(EXP)/results
exp-all: exp-results

# The task choice (docs/pilots.md "Meta-World: the task choice"): RVT alone, training seed 0, on groups of four candidate tasks at the
# experiment's budget, and the keyframe expert (the demonstrated keyframes replayed once: can the controller do the
# task at all) on the same 25 episodes.
# `OMP_NUM_THREADS=1 make -j2 exp-pilot`; each group's tables in EXP/pilot/g<N>/{eval,replay}/results.md.
EXP_PILOT_GROUPS = reach-v3,button-press-v3,drawer-open-v3,pick-place-v3 \
                   button-press-topdown-v3,door-open-v3,window-open-v3,plate-slide-v3 \
                   drawer-close-v3,handle-press-v3,coffee-button-v3,window-close-v3 \
                   door-close-v3,faucet-open-v3,button-press-wall-v3,reach-wall-v3 \
                   handle-press-side-v3,door-lock-v3,faucet-close-v3,lever-pull-v3
exp_pilot_n      = $(shell seq $(words $(EXP_PILOT_GROUPS)))
.PRECIOUS: $(EXP)/pilot/g%/demos/.done $(EXP)/pilot/g%/rvt/metrics.json
$(EXP)/pilot/g%/demos/.done: | install
	$(BIN)/mov3d demos generate --sim metaworld --tasks $(word $*,$(EXP_PILOT_GROUPS)) --episodes 20 --seed 0 \
	    --out $(EXP)/pilot/g$*/demos
	touch $@
$(EXP)/pilot/g%/rvt/metrics.json: $(EXP)/pilot/g%/demos/.done | install
	$(BIN)/mov3d train finetune --config $(EXP_FT) --demos $(EXP)/pilot/g$*/demos --out $(EXP)/pilot/g$*/rvt \
	    --encoder none --set finetune.seed=0 $(call exp_resume,$(EXP)/pilot/g$*/rvt)
$(EXP)/pilot/g%/eval/results.json: $(EXP)/pilot/g%/rvt/metrics.json | install
	$(call exp_eval,$(word $*,$(EXP_PILOT_GROUPS)),$(EXP_EPISODES)) \
	    --policy $(EXP)/pilot/g$*/rvt --out $(EXP)/pilot/g$*/eval
$(EXP)/pilot/g%/replay/results.json: | install
	$(call exp_eval,$(word $*,$(EXP_PILOT_GROUPS)),$(EXP_EPISODES)) \
	    --policy keyframe-expert --out $(EXP)/pilot/g$*/replay
exp-pilot: $(foreach n,$(exp_pilot_n),$(EXP)/pilot/g$(n)/eval/results.json $(EXP)/pilot/g$(n)/replay/results.json)
	cat $(foreach n,$(exp_pilot_n),$(EXP)/pilot/g$(n)/eval/results.md $(EXP)/pilot/g$(n)/replay/results.md)

# Held-out confirmation (docs/results.md "Held-out episodes"): every policy of the experiment on fresh episodes
# EXP_HELDOUT_FIRST.. of the same tasks, which the task choice never saw (it looked at episodes 0..24).
# EXP_HELDOUT_RUNS holds the policies: the experiment's runs, or (the committed experiment) the retrained ones of
# EXP/retrain/runs, each of which reproduces its committed episodes 0..24 exactly (EXP/retrain/README.md).
EXP_HELDOUT_FIRST ?= 25
EXP_HELDOUT_RUNS  ?= $(EXP)/runs
.PRECIOUS: $(EXP)/eval-heldout/%/results.json
.PHONY: exp-heldout
$(EXP)/eval-heldout/%/results.json: | install $(EXP_HELDOUT_RUNS)/%/metrics.json
	$(call exp_eval,$(EXP_TASKS),$(EXP_EPISODES)) --first-episode $(EXP_HELDOUT_FIRST) \
	    --policy $(EXP_HELDOUT_RUNS)/$* --out $(EXP)/eval-heldout/$*
# Which retrained policies reproduce their committed episodes 0..24 exactly (EXP/retrain/reproduce.md), over the
# reproduction evaluations written so far.
.PHONY: exp-reproduce
exp-reproduce: | install
	$(BIN)/mov3d results $(foreach r,$(EXP_RUNS_BY_CONDITION),$(dir $(wildcard $(EXP)/retrain/eval/$(r)/results.json))) --out $(EXP)/retrain \
	    --reproduces $(EXP)/eval
# The held-out tables over all runs, and over the runs whose retrained policy reproduced its committed episodes
# 0..24 exactly (EXP/retrain/reproduce.md: the very policies the committed tables report).
exp_reproduced = $$(same=$$(awk -F'|' '$$5 ~ /identical/ {gsub(/ /, "", $$2); print $$2}' $(EXP)/retrain/reproduce.md); \
    for r in $(EXP_RUNS_BY_CONDITION); do echo "$$same" | grep -qx $$r && echo $(EXP)/eval-heldout/$$r; done)
exp-heldout: $(foreach r,$(EXP_RUNS),$(EXP)/eval-heldout/$(r)/results.json) exp-reproduce | install
	$(BIN)/mov3d results $(foreach r,$(EXP_RUNS),$(EXP)/eval-heldout/$(r)) --out $(EXP)/results-heldout
	$(BIN)/mov3d results $(exp_reproduced) --out $(EXP)/results-heldout-reproduced

# ---------------------------------------------------------------------------------------------------------
# Generalisation under perturbation (COLOSSEUM's factors; docs/policy.md "Perturbations", docs/results.md).
# `make exp-perturb-expert`: the scripted expert under every factor (the table in docs/policy.md).
# `OMP_NUM_THREADS=1 make -j2 exp-perturb`: EXP_PERT_SEEDS training seeds of every condition under each factor
# (EXP_PERT_EPISODES per task and factor) and under `all` (EXP_EPISODES); the clean setting is the policy
# experiment's own evaluation of the same run on the same episodes (not run twice). Then the pooled Fig. 1b table:
# every drop paired with the clean outcomes of the same episodes; --pixels renders the first 3 episodes per task
# clean and perturbed as the policy sees them (a few minutes) and reports the share of its pixels each factor changes.
# One file target per run and part, so a rerun continues.
EXP_FACTORS       = mo_color,mo_texture,mo_size,ro_color,ro_texture,table_color,table_texture,light_color,distractor,background_texture,camera_pose
EXP_PERT_EPISODES ?= 10
EXP_PERT_ROWS     ?= rvt scratch mae geolink
EXP_PERT_SEEDS    ?= $(wordlist 1,3,$(EXP_SEEDS))
exp_pert_runs      = $(foreach c,$(EXP_PERT_ROWS),$(foreach s,$(EXP_PERT_SEEDS),$(c)-s$(s)))
exp_pert_parts     = $(foreach r,$(exp_pert_runs),$(EXP)/eval-perturb/$(r)/all $(EXP)/eval-perturb/$(r)/factors)
.PRECIOUS: $(EXP)/eval-perturb/%/all/results.json $(EXP)/eval-perturb/%/factors/results.json
.PHONY: exp-perturb exp-perturb-expert

exp-perturb-expert: install
	$(call exp_eval,$(EXP_TASKS),$(EXP_PERT_EPISODES)) \
	    --policy expert --perturb none,$(EXP_FACTORS),all --out $(EXP)/eval-perturb/expert

$(EXP)/eval-perturb/%/all/results.json: | install $(EXP)/runs/%/metrics.json
	$(call exp_eval,$(EXP_TASKS),$(EXP_EPISODES)) \
	    --perturb all --policy $(EXP)/runs/$* --out $(EXP)/eval-perturb/$*/all
$(EXP)/eval-perturb/%/factors/results.json: | install $(EXP)/runs/%/metrics.json
	$(call exp_eval,$(EXP_TASKS),$(EXP_PERT_EPISODES)) \
	    --perturb $(EXP_FACTORS) --policy $(EXP)/runs/$* --out $(EXP)/eval-perturb/$*/factors

exp-perturb: $(call exp_evals,$(exp_pert_runs)) $(addsuffix /results.json,$(exp_pert_parts)) | install
	$(BIN)/mov3d eval-table $(foreach r,$(exp_pert_runs),$(EXP)/eval/$(r)) $(exp_pert_parts) \
	    --pixels --out $(EXP)/eval-perturb/table.md

# ---------------------------------------------------------------------------------------------------------
# What the encoders learned (docs/results.md "What the encoders learned: a linear probe"): `mov3d probe`, ridge
# regression of the object, goal and gripper positions from frozen encoder features of Meta-World scenes rendered
# as the policy sees them, R² on held-out episodes (settings: [probe] of pipelines/base.toml; EXP_PROBE_SET adds
# options, e.g. EXP_PROBE_SET="--episodes 20").
# `make exp-probe`: random init (pt-geolink's architecture), MAE*, GeoLink and the encoder inside every finetuned
# policy under EXP_PROBE_POLICIES (RVT alone has none) -> EXP/probe/encoders/probe.{md,csv,png}.
# `make exp-probe-curve`: GeoLink pretrained again as pt-geolink was (recipe, corpus, steps), with an encoder
# snapshot every EXP_PROBE_EVERY steps (RUN/encoders/), then the probe over a random init (@0) and every snapshot
# -> EXP/probe/curve/probe.{md,csv,png}.
EXP_PROBE_SET      ?=
EXP_PROBE_EVERY    ?= 250
EXP_PROBE_POLICIES ?= $(EXP)/retrain/runs
exp_probe          = $(BIN)/mov3d probe --tasks $(EXP_TASKS) $(EXP_PROBE_SET)
exp_probe_policies = $(filter-out rvt-%,$(notdir $(patsubst %/,%,$(dir $(wildcard $(EXP_PROBE_POLICIES)/*/policy.safetensors)))))
.PHONY: exp-probe exp-probe-curve
.PRECIOUS: $(EXP)/runs/pt-geolink-curve/encoder.safetensors

exp-probe: | install $(EXP)/runs/pt-geolink/encoder.safetensors $(EXP)/runs/pt-mae/encoder.safetensors
	$(exp_probe) --out $(EXP)/probe/encoders \
	    --encoder random=scratch:$(EXP)/runs/pt-geolink/encoder.safetensors \
	    --encoder mae=$(EXP)/runs/pt-mae/encoder.safetensors --encoder geolink=$(EXP)/runs/pt-geolink/encoder.safetensors \
	    $(foreach r,$(exp_probe_policies),--encoder policy-$(r)=$(EXP_PROBE_POLICIES)/$(r))

$(EXP)/runs/pt-geolink-curve/encoder.safetensors: | install $(EXP)/corpus/.done
	$(BIN)/mov3d train pretrain --config pretrain_metaworld_cpu --shards $(EXP)/corpus/shards \
	    --out $(EXP)/runs/pt-geolink-curve $(EXP_PT_SET) --set pretrain.encoder_every=$(EXP_PROBE_EVERY)
exp-probe-curve: | install $(EXP)/runs/pt-geolink-curve/encoder.safetensors
	$(exp_probe) --out $(EXP)/probe/curve \
	    --encoder geolink@0=scratch:$(EXP)/runs/pt-geolink-curve/encoder.safetensors \
	    $$(for f in $(EXP)/runs/pt-geolink-curve/encoders/step-*.safetensors; do \
	        s=$${f##*step-}; echo "--encoder geolink@$$(expr $${s%.safetensors} + 0)=$$f"; done)

# ---------------------------------------------------------------------------------------------------------
# The paper's real-robot protocol at CPU scale, through the robot path (docs/robot.md; docs/results.md "Real-robot
# protocol"): two Meta-World tasks standing for the paper's two (a pick-and-place; a high-precision insertion),
# EXPR_DEMOS demonstrations each written as the bags a robot records (one exocentric camera, EXPR_CAMERA) and
# imported with `mov3d demos import`, keyframes by the via rule (peg-insert-side's keyframes are not replayable
# without it: EXPR/keyframe-rules); `finetune_real` (LAMB 2e-3, batch 16, 50 % warm-up as the paper's 2K of 4K) at
# EXPR_STEPS steps, RVT alone vs GeoLink (the policy experiment's pt-geolink encoder), EXPR_SEEDS training seeds;
# each policy evaluated through `act` on that camera (`mov3d eval --camera`), clean and under light colour, MO
# texture, distractor and all three, on the same EXPR_EPISODES episodes per task; the replay of the keyframes
# (keyframe-expert:via) and the expert under the same settings. `OMP_NUM_THREADS=1 make -j2 exp-robot`.
# Pilot rule: a task whose clean RVT-alone rate (seed 0) is 0 % or 100 % resolves nothing: `make exp-robot-pilot`
# first, then raise EXPR_STEPS or take the nearest learnable task of the same kind.
EXPR          ?= experiments/robot
# the second pilot (EXPR/pilot-steps2000) did pick-place-v3 in 25 of 25: by the pilot rule it resolves nothing, so
# the pick-and-place is its nearest harder kin, pick-place-wall-v3 (docs/results.md "Real-robot protocol")
EXPR_TASKS    ?= pick-place-wall-v3,peg-insert-side-v3
EXPR_INSERTION ?= peg-insert-side-v3   # its stages are reported: grasp, then insertion
EXPR_DEMOS    ?= 50
EXPR_CAMERA   ?= corner
EXPR_SEEDS    ?= 0 1 2
# the first pilot's 500 steps gave 0 % clean on both tasks (EXPR/pilot-steps500)
EXPR_STEPS    ?= 2000
EXPR_EPISODES ?= 25
# a checkpoint every 100 steps (about 5 minutes of one core): an interrupted run loses little when `make` resumes
# it (the interval is not a result parameter: a run resumes under another one)
EXPR_CKPT_EVERY ?= 100
# the workspace a user sets for the tasks (finetune_real's bounds are placeholders): set for the second pilot's
# pick-place-v3 and peg-insert-side-v3, whose keyframe targets span x -0.24..0.24, y 0.40..0.90, z 0.00..0.29 m;
# pick-place-wall-v3's (x -0.05..0.05, y 0.60..0.89, z 0.01..0.25 m) lie inside (`mov3d demos info EXPR/demos`;
# `train finetune` refuses targets outside the bounds, naming their extent); the first pilot used the policy
# experiment's table-wide [-0.55,0.25,-0.05,0.55,1.05,0.55]
EXPR_BOUNDS   ?= [-0.35,0.3,-0.05,0.35,1.0,0.45]
EXPR_SETTINGS  = none,light_color,mo_texture,distractor,light_color+mo_texture+distractor
EXPR_CONDS     = rvt geolink
exp_robot_encoder_rvt     = none
exp_robot_encoder_geolink = $(EXP)/runs/pt-geolink/encoder.safetensors
EXPR_RUNS      = $(foreach s,$(EXPR_SEEDS),$(foreach c,$(EXPR_CONDS),$(c)-s$(s)))
exp_robot_eval = $(BIN)/mov3d eval --sim metaworld --tasks $(EXPR_TASKS) --episodes $(EXPR_EPISODES) --seed 0 \
                 --no-baselines --perturb $(EXPR_SETTINGS)
.PRECIOUS: $(EXPR)/runs/%/metrics.json $(EXPR)/eval/%/results.json $(EXPR)/.stamps/%
.PHONY: exp-robot exp-robot-pilot

# per task (a stamp each under EXPR/.stamps), so a changed EXPR_TASKS generates and imports only the new task
expr_task_list  = $(subst $(comma), ,$(EXPR_TASKS))
expr_tasks_toml = [$(subst $(space),$(comma),$(patsubst %,"%",$(expr_task_list)))]
$(EXPR)/.stamps/bags-%: | install  # native episodes (kept for the keyframe check) + the bags a robot would record
	$(BIN)/mov3d demos generate --sim metaworld --tasks $* --episodes $(EXPR_DEMOS) --seed 0 \
	    --keyframes via --out $(EXPR)/native --as-bags $(EXPR)/bags --bag-camera $(EXPR_CAMERA)
	mkdir -p $(@D) && touch $@
# $(call expr_import,TASK,RECORDINGS): the one import command, so listed and unlisted recordings get the same options
expr_import = $(BIN)/mov3d demos import $(2) --out $(EXPR)/demos --task $(1) --keyframes via
# A task with an import-order list (EXPR/import-order/TASK.txt) has its listed recordings imported first, one call
# each in that order (each call numbers its recording next), so the episodes are numbered as the committed runs'
# were (their policy.json demos.sha256): peg-insert-side-v3's were imported before the importer sorted naturally.
# The rest (all of a task without a list) in one call, in natural order; what is already imported is skipped.
$(EXPR)/.stamps/demos-%: $(EXPR)/.stamps/bags-% | install  # the robot path: bags -> episodes, each task's own folder
	if test -f $(EXPR)/import-order/$*.txt; then for r in $$(grep -v '^#' $(EXPR)/import-order/$*.txt); do \
	    $(call expr_import,$*,$(EXPR)/bags/$*/$$r) > /dev/null || exit 1; done; fi
	$(call expr_import,$*,$(EXPR)/bags/$*/episode*)
	$(BIN)/mov3d demos info $(EXPR)/demos/$*
	touch $@
$(EXPR)/runs/%/metrics.json: | install $(foreach t,$(expr_task_list),$(EXPR)/.stamps/demos-$(t)) \
                               $(EXP)/runs/pt-geolink/encoder.safetensors
	$(BIN)/mov3d train finetune --config finetune_real --demos $(EXPR)/demos --out $(EXPR)/runs/$* \
	    --encoder $(exp_robot_encoder_$(firstword $(subst -s, ,$*))) --set finetune.seed=$(lastword $(subst -s, ,$*)) \
	    --set 'finetune.tasks=$(expr_tasks_toml)' \
	    --set finetune.steps=$(EXPR_STEPS) --set finetune.warmup_steps=$$(( $(EXPR_STEPS) / 2 )) \
	    --set 'policy.bounds=$(EXPR_BOUNDS)' --set finetune.ckpt_every=$(EXPR_CKPT_EVERY) $(call exp_resume,$(EXPR)/runs/$*)
$(EXPR)/eval/%/results.json: | install $(EXPR)/runs/%/metrics.json
	$(exp_robot_eval) --camera $(EXPR_CAMERA) --policy $(EXPR)/runs/$* --out $(EXPR)/eval/$*
$(EXPR)/eval/controls/results.json: | install
	$(exp_robot_eval) --policy keyframe-expert:via,expert --out $(EXPR)/eval/controls
exp-robot-pilot: $(EXPR)/eval/rvt-s0/results.json | install
	cat $(EXPR)/eval/rvt-s0/results.md
exp-robot: $(foreach r,$(EXPR_RUNS),$(EXPR)/eval/$(r)/results.json) $(EXPR)/eval/controls/results.json | install
	$(BIN)/mov3d eval-table $(foreach r,$(EXPR_RUNS),$(EXPR)/eval/$(r)) --relative --grasp-stage $(EXPR_INSERTION) --out $(EXPR)/table.md
	$(BIN)/mov3d results $(foreach r,$(EXPR_RUNS),$(EXPR)/eval/$(r)) $(EXPR)/eval/controls --out $(EXPR)/results

# ---------------------------------------------------------------------------------------------------------
# The orientation experiment (docs/results.md "robosuite: a gripper that must turn"): robosuite's tasks whose success
# needs the gripper's orientation (docs/simulators.md), EXPS_DEMOS expert demonstrations each with the orientation in
# every keyframe target, `finetune_robosuite` (RVT's 72 rotation bins per Euler axis) at EXPS_STEPS steps, RVT alone vs
# GeoLink (the policy experiment's pt-geolink encoder, finetuned jointly), EXPS_SEEDS paired training seeds; every
# policy evaluated on the same EXPS_EPISODES episodes per task as it decides and with every keyframe at the episode's
# start orientation (`--fixed-rotation`: EXPS/eval-fixed), the controls (expert, keyframe replay, the replay at fixed
# rotation) on the same episodes. `OMP_NUM_THREADS=1 make -j2 exp-robosuite` resumes all of it.
# Pilot rule: a task whose RVT-alone seed-0 rate is 0 % or 100 % resolves nothing: `make exp-robosuite-pilot` first,
# then raise EXPS_STEPS (or replace a task that stays at 0, and say so). The 2,000-step pilot (EXPS/pilot-steps2000/:
# NutAssemblySquare 0 of 25 for RVT alone and GeoLink) raised it to 4,000.
# The 4,000-step pilot (EXPS/pilot-steps4000/) left NutAssemblySquare and PickPlaceBar at 0 (grasped, never placed):
# their placements were revised (the nut's yaw in half a turn, the tray 9 cm wide: docs/simulators.md); the pilot
# ran again on the revised tasks (EXPS/pilot-revised/: NutAssemblySquare 0 of 25 for RVT alone and GeoLink, its grasps
# slipping before the carry: results.md's goal_offset table; the replay decoded through 56 px heatmaps, EXPS/eval/
# heatmap-56, places 17 of 25 nuts) and raised it to 8,000, with 224 px heatmaps (docs/results.md). There RVT alone's
# seed 0 (EXPS/eval/rvt-s0) placed 5, 20 and 4 of 25: every task inside (0, 100 %), the pilot rule met.
# An 8,000-step finetune outlasts a working session: `make exp-robosuite-keep` stages what a fresh clone needs to go on
# (an unfinished run's checkpoint, 13-17 MB; a finished run's weights while an evaluation of them is missing; every
# run's small files) and unstages the weights of runs whose evaluations are done. The demonstrations are not committed
# (359 MB): a clone regenerates them (8 min on an AVX-512 machine, 15 on the AVX2 one before), the same episodes in the
# bytes of its CPU's renderer (docs/simulators.md, "Rendering and the CPU"; a resumed run records each sitting's
# fingerprint and warns where it changed).
EXPS          ?= experiments/robosuite
EXPS_TASKS    ?= NutAssemblySquare,LiftBar,PickPlaceBar
EXPS_DEMOS    ?= 50
EXPS_SEEDS    ?= 0 1 2
EXPS_STEPS    ?= 8000
EXPS_EPISODES ?= 25
EXPS_CKPT_EVERY ?= 100
EXPS_CONDS     = rvt geolink
exp_rs_encoder_rvt     = none
exp_rs_encoder_geolink = $(EXP)/runs/pt-geolink/encoder.safetensors
EXPS_RUNS      = $(foreach s,$(EXPS_SEEDS),$(foreach c,$(EXPS_CONDS),$(c)-s$(s)))
exp_rs_eval    = $(BIN)/mov3d eval --sim robosuite --tasks $(EXPS_TASKS) --episodes $(EXPS_EPISODES) --seed 0 --no-baselines
.PRECIOUS: $(EXPS)/runs/%/metrics.json $(EXPS)/eval/%/results.json $(EXPS)/eval-fixed/%/results.json $(EXPS)/.stamps/%
.PHONY: exp-robosuite exp-robosuite-pilot exp-robosuite-keep

$(EXPS)/.stamps/demos: | install-robosuite
	$(BIN)/mov3d demos generate --sim robosuite --tasks $(EXPS_TASKS) --episodes $(EXPS_DEMOS) --seed 0 --out $(EXPS)/demos
	$(BIN)/mov3d demos info $(EXPS)/demos
	mkdir -p $(@D) && touch $@
# A finished run (its metrics.json committed) needs no demonstrations: they are a prerequisite only of a run still to
# train, so `make exp-robosuite` on a clone holding every run rewrites the tables without regenerating 359 MB of them.
.SECONDEXPANSION:
unless_built = $(if $(wildcard $(1)),,$(2))
$(EXPS)/runs/%/metrics.json: | install-robosuite $$(call unless_built,$$@,$(EXPS)/.stamps/demos)  # pt-geolink's encoder: committed
	$(BIN)/mov3d train finetune --config finetune_robosuite --demos $(EXPS)/demos --out $(EXPS)/runs/$* \
	    --encoder $(exp_rs_encoder_$(firstword $(subst -s, ,$*))) --set finetune.seed=$(lastword $(subst -s, ,$*)) \
	    --set finetune.steps=$(EXPS_STEPS) --set finetune.ckpt_every=$(EXPS_CKPT_EVERY) $(call exp_resume,$(EXPS)/runs/$*)
$(EXPS)/eval/%/results.json: | install-robosuite $(EXPS)/runs/%/metrics.json
	$(exp_rs_eval) --policy $(EXPS)/runs/$* --out $(EXPS)/eval/$*
$(EXPS)/eval-fixed/%/results.json: | install-robosuite $(EXPS)/runs/%/metrics.json
	$(exp_rs_eval) --fixed-rotation --policy $(EXPS)/runs/$* --out $(EXPS)/eval-fixed/$*
$(EXPS)/eval/controls/results.json: | install-robosuite
	$(exp_rs_eval) --policy expert,keyframe-expert --out $(EXPS)/eval/controls
$(EXPS)/eval-fixed/controls/results.json: | install-robosuite
	$(exp_rs_eval) --fixed-rotation --policy keyframe-expert --out $(EXPS)/eval-fixed/controls
$(EXPS)/eval/heatmap-%/results.json: | install-robosuite  # the replay's ceiling at a policy's heatmap resolution
	$(exp_rs_eval) --policy keyframe-expert:heatmap=$* --out $(EXPS)/eval/heatmap-$*
exp-robosuite-keep:  # stage what a clone needs to go on: a finished run's weights (every evaluation re-runs from them), an unfinished run's checkpoint
	@for r in $(EXPS_RUNS); do d=$(EXPS)/runs/$$r; [ -d $$d ] || continue; \
	  git add $$d; ck=$$d/checkpoints/last.safetensors; w=$$d/policy.safetensors; \
	  if [ ! -f $$d/metrics.json ]; then if [ -f $$ck ]; then git add -f $$ck; echo "$$r: unfinished, its checkpoint staged"; fi; \
	  else git add -f $$w; git rm -q --cached --ignore-unmatch $$ck; echo "$$r: finished, its weights staged"; fi; done
# The six runs trained again from the committed recipe (EXPS_RETRAIN; the demonstrations regenerated by the rule
# above), their weights committed (exp-robosuite-keep EXPS=$(EXPS_RETRAIN)): evaluated on episodes 0..24 to count
# how many of the committed outcomes they reproduce (reproduce.md), and as given and at fixed rotation on held-out
# episodes 25..49 of each task (EXPS_HELDOUT_FIRST), which no choice of tasks, heatmap size or budget ever saw.
# `OMP_NUM_THREADS=1 make -j2 exp-robosuite-heldout`.
EXPS_RETRAIN ?= $(EXPS)/retrain
EXPS_HELDOUT_FIRST ?= 25
.PRECIOUS: $(EXPS)/eval-heldout/%/results.json $(EXPS)/eval-heldout-fixed/%/results.json
.PHONY: exp-robosuite-heldout exp-robosuite-heldout-here
$(EXPS)/eval-heldout/%/results.json: | install-robosuite $(EXPS)/runs/%/metrics.json
	$(exp_rs_eval) --first-episode $(EXPS_HELDOUT_FIRST) --policy $(EXPS)/runs/$* --out $(EXPS)/eval-heldout/$*
$(EXPS)/eval-heldout-fixed/%/results.json: | install-robosuite $(EXPS)/runs/%/metrics.json
	$(exp_rs_eval) --first-episode $(EXPS_HELDOUT_FIRST) --fixed-rotation --policy $(EXPS)/runs/$* \
	    --out $(EXPS)/eval-heldout-fixed/$*
exp-robosuite-heldout: | install-robosuite
	$(MAKE) EXPS=$(EXPS_RETRAIN) EXPS_REFERENCE=$(EXPS) exp-robosuite-heldout-here
exp-robosuite-heldout-here: $(foreach r,$(EXPS_RUNS),$(EXPS)/eval/$(r)/results.json $(EXPS)/eval-heldout/$(r)/results.json \
                                                     $(EXPS)/eval-heldout-fixed/$(r)/results.json)
	$(BIN)/mov3d results $(foreach r,$(EXPS_RUNS),$(EXPS)/eval/$(r)) --out $(EXPS)/results \
	    --reproduces $(EXPS_REFERENCE)/eval
	$(BIN)/mov3d results $(foreach r,$(EXPS_RUNS),$(EXPS)/eval-heldout/$(r) $(EXPS)/eval-heldout-fixed/$(r)) \
	    --out $(EXPS)/results-heldout
# The scripted expert and the keyframe replay under each of robosuite's perturbation factors (mov3d.sim.robosuite_perturb;
# docs/simulators.md "Perturbations"): they read the state, not the images, so their success is the clean one.
EXPS_FACTORS = mo_color,mo_texture,ro_color,ro_texture,table_color,table_texture,light_color,background_texture,camera_pose
EXPS_PERT_EPISODES ?= 10
.PHONY: exp-perturb-robosuite
exp-perturb-robosuite: $(EXPS)/eval-perturb/controls/results.json
$(EXPS)/eval-perturb/controls/results.json: | install-robosuite
	$(BIN)/mov3d eval --sim robosuite --tasks $(EXPS_TASKS) --episodes $(EXPS_PERT_EPISODES) --seed 0 --no-baselines \
	    --policy expert,keyframe-expert --perturb none,$(EXPS_FACTORS) --out $(EXPS)/eval-perturb/controls
exp-robosuite-pilot: $(EXPS)/eval/rvt-s0/results.json $(EXPS)/eval-fixed/rvt-s0/results.json | install-robosuite
	cat $(EXPS)/eval/rvt-s0/results.md $(EXPS)/eval-fixed/rvt-s0/results.md
exp-robosuite: $(foreach r,$(EXPS_RUNS),$(EXPS)/eval/$(r)/results.json $(EXPS)/eval-fixed/$(r)/results.json) \
               $(EXPS)/eval/controls/results.json $(EXPS)/eval-fixed/controls/results.json \
               $(EXPS)/eval/heatmap-224/results.json | install-robosuite
	$(BIN)/mov3d results $(foreach r,$(EXPS_RUNS),$(EXPS)/eval/$(r) $(EXPS)/eval-fixed/$(r)) \
	    $(EXPS)/eval/controls $(EXPS)/eval-fixed/controls $(EXPS)/eval/heatmap-224 --out $(EXPS)/results

# ---------------------------------------------------------------------------------------------------------
# Beside LeRobot's policies (docs/results.md "Beside LeRobot's policies: ACT and Diffusion Policy"): LeRobot's ACT
# and Diffusion Policy, trained by LeRobot's own trainer (`mov3d train lerobot`: lerobot-train in .venv-lerobot,
# offline, one thread, no pretrained backbone, the policies' defaults) on the orientation experiment's
# demonstrations as a LeRobotDataset of every control step (`--as-lerobot`: EXPP_CAMERAS at EXPP_SIZE px, RGB only —
# ACT and Diffusion Policy take no depth), each for RVT alone's CPU budget: its three runs' mean training CPU-s
# (EXPP_BUDGET, from experiments/robosuite/runs/rvt-s*/metrics.json), the steps set from a pilot's CPU-s per step
# (EXPP_ACT_STEPS, EXPP_DP_STEPS; every run records what it cost: RUN/mov3d-train.json); ACT at EXPP_SEEDS, Diffusion
# Policy at seed 0, and ACT seed 0 at 4x the budget. Every policy evaluated on held-out episodes 25..49 of each task
# (EXPS_HELDOUT_FIRST), which no choice saw, beside RVT alone's retrained runs (exp-robosuite-heldout). A run resumes
# from its last checkpoint; `OMP_NUM_THREADS=1 make -j2 exp-peers`.
EXPP            ?= $(EXPS)/peers
EXPP_DEMOS      ?= $(EXPS)/demos
EXPP_DATA        = $(EXPP)/lerobot-rgb96
EXPP_CAMERAS    ?= agentview,sideview
EXPP_SIZE       ?= 96
EXPP_BUDGET     ?= 6714
EXPP_ACT_STEPS  ?= 2600
EXPP_DP_STEPS   ?= 560
EXPP_SEEDS      ?= 0 1 2
EXPP_RUNS        = $(addprefix act-s,$(EXPP_SEEDS)) diffusion-s0 act4x-s0
exp_peer_policy  = $(if $(findstring diffusion,$(1)),diffusion,act)
exp_peer_steps   = $(if $(findstring diffusion,$(1)),$(EXPP_DP_STEPS),$(if $(findstring 4x,$(1)),$$(( 4 * $(EXPP_ACT_STEPS) )),$(EXPP_ACT_STEPS)))
# Diffusion Policy samples with DDIM in 10 steps (the Diffusion Policy paper's real-world setting) instead of its
# default 100 DDPM steps: the same trained weights and noise schedule, ~10x less CPU per decision (benchmarks/
# peer_act_cost.py measures both); ACT acts as trained. Recorded in results.json (inference_overrides).
EXPP_DP_SAMPLING ?= num_inference_steps=10+noise_scheduler_type=DDIM
exp_peer_spec    = lerobot:$(EXPP)/runs/$(1)$(if $(findstring diffusion,$(1)),:$(EXPP_DP_SAMPLING))
exp_peer_save    = $(if $(findstring 4x,$(1)),1000,$(if $(findstring diffusion,$(1)),140,500))
.PRECIOUS: $(EXPP)/runs/%/.done $(EXPP)/eval-heldout/%/results.json
.PHONY: exp-peers
$(EXPP)/.stamps/data: | install-robosuite lerobot
	$(BIN)/mov3d demos generate --sim robosuite --tasks $(EXPS_TASKS) --episodes $(EXPS_DEMOS) --seed 0 --out $(EXPP_DEMOS) \
	    --as-lerobot $(EXPP_DATA) --lerobot-cameras $(EXPP_CAMERAS) --lerobot-size $(EXPP_SIZE) --no-lerobot-depth
	mkdir -p $(@D) && touch $@
$(EXPP)/runs/%/.done: | $(EXPP)/.stamps/data
	$(BIN)/mov3d train lerobot --dataset $(EXPP_DATA) --out $(EXPP)/runs/$* --policy $(call exp_peer_policy,$*) \
	    --steps $(call exp_peer_steps,$*) --seed $(lastword $(subst -s, ,$*)) --save-freq $(call exp_peer_save,$*) --log-freq 50
	touch $@
$(EXPP)/eval-heldout/%/results.json: | install-robosuite $(EXPP)/runs/%/.done
	$(exp_rs_eval) --first-episode $(EXPS_HELDOUT_FIRST) --policy $(call exp_peer_spec,$*) --out $(EXPP)/eval-heldout/$*
exp_peer_rvt     = $(foreach s,$(EXPS_SEEDS),$(EXPS_RETRAIN)/eval-heldout/rvt-s$(s))
exp-peers: $(foreach r,$(EXPP_RUNS),$(EXPP)/eval-heldout/$(r)/results.json) | install
	$(MAKE) EXPS=$(EXPS_RETRAIN) $(addsuffix /results.json,$(exp_peer_rvt))
	$(BIN)/mov3d results $(foreach r,$(EXPP_RUNS),$(EXPP)/eval-heldout/$(r)) $(exp_peer_rvt) --out $(EXPP)/results
