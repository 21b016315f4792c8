# Two commands for a newcomer: `make demo` (the whole pipeline on the embedded demo data) and
# `make test` (the test suite). Both install the system packages they need (.ci/system-packages: as root or
# with sudo, else it stops with the exact apt-get command), then create ./.venv and install mov3d from this checkout.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
WORK   ?= mov3d-work
DEMO_TASKS = reach-v3,button-press-v3

.PHONY: demo test install system clean docs exp-demos exp-corpus exp-pretrain-geolink exp-pretrain-mae exp-rvt \
        exp-scratch exp-mae exp-geolink exp-controls exp-blank exp-results exp-all

system:
	@PYTHON=$(PYTHON) bash .ci/system-packages

$(BIN)/.mov3d-installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# the CPU build, from the local wheel: a bare `torch` would pull a multi-GB CUDA build
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,ray]'
	touch $@

install: system $(BIN)/.mov3d-installed

# One OpenMP/BLAS thread per process: on a small shared machine torch's two threads per process fight for the
# cores (pretrain and finetune ran 3x slower with 2 than with 1 on this 2-core machine under load); override by
# setting OMP_NUM_THREADS.
demo: export OMP_NUM_THREADS ?= 1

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

test: install
	$(BIN)/python -m pytest -q

docs: install
	$(BIN)/python -m mov3d.docs_cli > docs/cli.md

clean:
	rm -rf $(WORK)

# ---------------------------------------------------------------------------------------------------------
# The policy experiment of docs/results.md: one target per step, each resumable (rerun after an interruption).
# Four conditions x EXP_SEEDS paired training seeds (seed s: the same initialisation of the shared policy, batch
# order and augmentation in every condition), each evaluated on the same EXP_EPISODES seeded episodes per task.
EXP          ?= $(WORK)/experiment
EXP_TASKS    ?= reach-v3,button-press-v3,drawer-open-v3,pick-place-v3
EXP_SEEDS    ?= 0 1 2 3 4 5 6 7
EXP_EPISODES ?= 25
EXP_FT       ?= finetune_metaworld_cpu
EXP_FT_SET   ?=
# both encoders at the policy's resolution (224 px, 14 x 14 patches of 16 px), same corpus, same steps
EXP_PT_SET   ?= --set model.img_size=224 --set model.topk=8
EXP_BEST     ?= geolink
exp_resume    = $$(test -f $(1)/checkpoints/last.safetensors && echo --resume)
exp_pt_resume = $$(test -f $(1)/checkpoints/last.pt && echo --resume)

exp-demos: install  # 20 successful expert episodes per task, each its own seeded layout (seeds < 1,000,000)
	$(BIN)/mov3d demos generate --sim metaworld --tasks $(EXP_TASKS) --episodes 20 --seed 0 --out $(EXP)/demos
	$(BIN)/mov3d demos info $(EXP)/demos

exp-corpus: install  # the pretraining corpus: 500 Meta-World scenes (50 tasks x 10) + the procedural data at n = 32
	$(BIN)/mov3d demos scenes --out $(EXP)/scenes --per-task 10 --seed 0
	$(BIN)/mov3d ingest toscene --root $(EXP)/scenes --variant vanilla --work $(EXP)/corpus
	$(BIN)/mov3d ingest demo --n 32 --work $(EXP)/corpus
	$(BIN)/mov3d render --work $(EXP)/corpus

# $(1) recipe, $(2) run name
define exp_pretrain
	$(BIN)/mov3d train pretrain --config $(1) --shards $(EXP)/corpus/shards --out $(EXP)/runs/$(2) $(EXP_PT_SET) \
	    $(call exp_pt_resume,$(EXP)/runs/$(2))
endef

exp-pretrain-geolink: install
	$(call exp_pretrain,pretrain_metaworld_cpu,pt-geolink)
exp-pretrain-mae: install
	$(call exp_pretrain,pretrain_metaworld_cpu_mae_star,pt-mae)

# $(1) condition, $(2) --encoder: one finetune per training seed at the same budget, then evaluate every seed
define exp_condition
	for s in $(EXP_SEEDS); do r=$(EXP)/runs/$(1)-s$$s; \
	  $(BIN)/mov3d train finetune --config $(EXP_FT) --demos $(EXP)/demos --encoder $(2) --out $$r \
	      --set finetune.seed=$$s $(EXP_FT_SET) $(call exp_resume,$$r) || exit 1; done
	$(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) --episodes $(EXP_EPISODES) --seed 0 --no-baselines \
	    --policy $(call exp_runs,$(1)) --out $(EXP)/eval/$(1)
endef
comma        := ,
empty        :=
space        := $(empty) $(empty)
exp_runs      = $(subst $(space),$(comma),$(foreach s,$(EXP_SEEDS),$(EXP)/runs/$(1)-s$(s)))

exp-rvt: install  # RVT alone: no GeoLink branch (the paper's "RVT" row)
	$(call exp_condition,rvt,none)
exp-scratch: install  # GeoLink from scratch: random init (the pretrained encoder's architecture), finetuned jointly
	$(call exp_condition,scratch,scratch:$(EXP)/runs/pt-geolink/encoder.safetensors)
exp-mae: install  # MAE*-pretrained, finetuned jointly
	$(call exp_condition,mae,$(EXP)/runs/pt-mae/encoder.safetensors)
exp-geolink: install  # GeoLink-pretrained, finetuned jointly
	$(call exp_condition,geolink,$(EXP)/runs/pt-geolink/encoder.safetensors)
exp-controls: install  # the scripted expert, no-op and the blind average demonstration, on the same episodes
	$(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) --episodes $(EXP_EPISODES) --seed 0 \
	    --policy expert,noop,open-loop:$(EXP)/demos --no-baselines --out $(EXP)/eval/controls
exp-blank: install  # every seed of EXP_BEST fed blank images (must fall to the no-op / blind rate)
	$(BIN)/mov3d eval --sim metaworld --tasks $(EXP_TASKS) --episodes $(EXP_EPISODES) --seed 0 --no-baselines --blank \
	    --policy $(call exp_runs,$(EXP_BEST)) --out $(EXP)/eval/blank
exp-results: install  # the tables of docs/results.md from every eval output
	$(BIN)/mov3d results $(EXP)/eval/*/ --out $(EXP)/results
exp-all: exp-demos exp-corpus exp-pretrain-geolink exp-pretrain-mae exp-rvt exp-scratch exp-mae exp-geolink \
         exp-controls exp-blank exp-results

# ---------------------------------------------------------------------------------------------------------
# Generalisation under perturbation (COLOSSEUM's factors; docs/policy.md "Perturbations", docs/results.md).
# `make exp-perturb-expert`: the scripted expert under every factor (the table in docs/policy.md).
# `OMP_NUM_THREADS=1 make -j2 exp-perturb`: every condition's training seeds under each factor
# (EXP_PERT_EPISODES per task and factor) and under `all` and the clean setting (EXP_EPISODES), then the pooled
# Fig. 1b table. Each part is skipped once its results.csv exists (rerun = continue).
EXP_FACTORS       = mo_color,mo_texture,mo_size,ro_color,ro_texture,table_color,table_texture,light_color,distractor,background_texture,camera_pose
EXP_PERT_EPISODES = 10
EXP_PERT_ROWS     = rvt scratch mae geolink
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
