# Two commands for a newcomer: `make demo` (the whole pipeline on the embedded demo data) and
# `make test` (the test suite). Both create ./.venv and install mov3d from this checkout.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
WORK   ?= mov3d-work
# a second `make demo` continues the finished tiny pretraining run instead of refusing to overwrite it
RESUME  = $(if $(wildcard $(WORK)/runs/pretrain-tiny/checkpoints/last.pt),--resume,)
FT_RESUME = $(if $(wildcard $(WORK)/runs/finetune-tiny/checkpoints/last.pt),--resume,)
DEMO_TASKS = reach-v3,button-press-v3

.PHONY: demo test install clean docs exp-demos exp-corpus-in exp-corpus-out exp-pretrain-geolink \
        exp-pretrain-mae exp-pretrain-geolink-ood exp-row-a exp-row-b exp-row-b-ood exp-row-c exp-row-de exp-row-f

$(BIN)/.mov3d-installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# the CPU build, from the local wheel: a bare `torch` would pull a multi-GB CUDA build
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,ray]'
	touch $@

install: $(BIN)/.mov3d-installed

demo: install
	$(BIN)/mov3d build demo --work $(WORK)
	$(BIN)/mov3d train pretrain --work $(WORK) --config pretrain_tiny --out $(WORK)/runs/pretrain-tiny $(RESUME)
	$(BIN)/mov3d demos generate --sim metaworld --tasks $(DEMO_TASKS) --episodes 4 --out $(WORK)/demos
	$(BIN)/mov3d train finetune --config finetune_tiny --demos $(WORK)/demos \
	    --encoder $(WORK)/runs/pretrain-tiny/encoder.safetensors --out $(WORK)/runs/finetune-tiny $(FT_RESUME)
	$(BIN)/mov3d eval --sim metaworld --policy $(WORK)/runs/finetune-tiny --tasks $(DEMO_TASKS) --episodes 4 \
	    --out $(WORK)/eval
	$(BIN)/mov3d stats --work $(WORK)

test: install
	$(BIN)/python -m pytest -q

docs: install
	$(BIN)/python -m mov3d.docs_cli > docs/cli.md

clean:
	rm -rf $(WORK)

# ---------------------------------------------------------------------------------------------------------
# The policy experiment of docs/results.md: one target per row (each resumable; rows depend on their data).
EXP          ?= $(WORK)/experiment
EXP_TASKS     = reach-v3,button-press-v3,drawer-open-v3,pick-place-v3
EXP_SEEDS     = 0 1 2
EXP_EPISODES  = 25
EXP_BEST     ?= scratch-s0
comma        := ,
empty        :=
space        := $(empty) $(empty)
exp_runs      = $(subst $(space),$(comma),$(foreach s,$(EXP_SEEDS),$(EXP)/runs/ft-$(1)-s$(s)))
exp_resume    = $$(test -f $(1)/checkpoints/last.pt && echo --resume)

exp-demos: install
	$(BIN)/mov3d demos generate --sim metaworld --tasks $(EXP_TASKS) --episodes 20 --seed 0 --out $(EXP)/demos

exp-corpus-in: install  # in-domain: 500 Meta-World scenes (50 tasks x 10) + the procedural data at n = 32
	$(BIN)/mov3d demos scenes --out $(EXP)/scenes --per-task 10 --seed 0
	$(BIN)/mov3d ingest toscene --root $(EXP)/scenes --variant vanilla --work $(EXP)/corpus-in
	$(BIN)/mov3d ingest demo --n 32 --work $(EXP)/corpus-in
	$(BIN)/mov3d render --work $(EXP)/corpus-in

exp-corpus-out: install  # no Meta-World asset: the procedural data only, at n = 128 (512 clouds)
	$(BIN)/mov3d ingest demo --n 128 --work $(EXP)/corpus-out
	$(BIN)/mov3d render --work $(EXP)/corpus-out

# $(1) recipe, $(2) corpus, $(3) run name
define exp_pretrain
	$(BIN)/mov3d train pretrain --config $(1) --shards $(EXP)/$(2)/shards --out $(EXP)/runs/$(3) \
	    $(call exp_resume,$(EXP)/runs/$(3))
endef

exp-pretrain-geolink: install
	$(call exp_pretrain,pretrain_metaworld_cpu,corpus-in,pt-geolink-in)
exp-pretrain-mae: install
	$(call exp_pretrain,pretrain_metaworld_cpu_mae_star,corpus-in,pt-mae-in)
exp-pretrain-geolink-ood: install
	$(call exp_pretrain,pretrain_metaworld_cpu,corpus-out,pt-geolink-out)

# $(1) row name, $(2) --encoder: finetune once per training seed at the same budget, then evaluate every seed
define exp_row
	for s in $(EXP_SEEDS); do r=$(EXP)/runs/ft-$(1)-s$$s; \
	  $(BIN)/mov3d train finetune --config finetune_metaworld_cpu --demos $(EXP)/demos --encoder $(2) --out $$r \
	      --set finetune.seed=$$s $(call exp_resume,$$r) || exit 1; done
	$(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) --episodes $(EXP_EPISODES) --seed 0 --no-baselines \
	    --policy $(call exp_runs,$(1)) --out $(EXP)/eval/$(1)
endef

exp-row-a: install  # (a) a GeoLink encoder at random initialisation (frozen), the policy trained from scratch
	$(call exp_row,scratch,scratch)
exp-row-b: install  # (b) GeoLink pretrained in-domain
	$(call exp_row,geolink-in,$(EXP)/runs/pt-geolink-in/encoder.safetensors)
exp-row-b-ood: install  # (b') GeoLink pretrained without any Meta-World asset
	$(call exp_row,geolink-out,$(EXP)/runs/pt-geolink-out/encoder.safetensors)
exp-row-c: install  # (c) MAE* pretrained in-domain
	$(call exp_row,mae-in,$(EXP)/runs/pt-mae-in/encoder.safetensors)
exp-row-de: install  # (d) the scripted expert, (e) no-op and the blind average demonstration, on the same episodes
	$(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) --episodes $(EXP_EPISODES) --seed 0 \
	    --policy expert,noop,open-loop:$(EXP)/demos --no-baselines --out $(EXP)/eval/baselines
exp-row-f: install  # (f) the best policy fed blank images: EXP_BEST=<row>-s<seed>, e.g. geolink-in-s0
	$(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) --episodes $(EXP_EPISODES) --seed 0 --no-baselines --blank \
	    --policy $(EXP)/runs/ft-$(EXP_BEST) --out $(EXP)/eval/blank-$(EXP_BEST)

# ---------------------------------------------------------------------------------------------------------
# Generalisation under perturbation (COLOSSEUM's factors; docs/policy.md "Perturbations", docs/results.md).
# `make exp-perturb-expert`: the scripted expert under every factor (the table in docs/policy.md).
# `OMP_NUM_THREADS=1 make -j2 exp-perturb`: every condition's training seeds under each factor
# (EXP_PERT_EPISODES per task and factor) and under `all` and the clean setting (EXP_EPISODES), then the pooled
# Fig. 1b table. Each part is skipped once its results.csv exists (rerun = continue).
EXP_FACTORS       = mo_color,mo_texture,mo_size,ro_color,ro_texture,table_color,table_texture,light_color,distractor,background_texture,camera_pose
EXP_PERT_EPISODES = 10
EXP_PERT_ROWS     = scratch geolink-in geolink-out mae-in
.PHONY: exp-perturb exp-perturb-expert $(addprefix exp-perturb-,$(EXP_PERT_ROWS))

exp-perturb-expert: install
	$(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) --episodes $(EXP_PERT_EPISODES) --seed 0 --no-baselines \
	    --policy expert --perturb none,$(EXP_FACTORS),all --out $(EXP)/eval-perturb/expert

$(addprefix exp-perturb-,$(EXP_PERT_ROWS)): exp-perturb-%: install
	test -f $(EXP)/eval-perturb/$*/clean-all/results.csv || $(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) \
	    --episodes $(EXP_EPISODES) --seed 0 --no-baselines --perturb none,all --policy $(call exp_runs,$*) \
	    --out $(EXP)/eval-perturb/$*/clean-all
	test -f $(EXP)/eval-perturb/$*/factors/results.csv || $(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) \
	    --episodes $(EXP_PERT_EPISODES) --seed 0 --no-baselines --perturb $(EXP_FACTORS) --policy $(call exp_runs,$*) \
	    --out $(EXP)/eval-perturb/$*/factors

exp-perturb: $(addprefix exp-perturb-,$(EXP_PERT_ROWS))
	$(BIN)/mov3d eval-table $(foreach r,$(EXP_PERT_ROWS),$(EXP)/eval-perturb/$(r)/clean-all $(EXP)/eval-perturb/$(r)/factors) \
	    --out $(EXP)/eval-perturb/table.md
