# Two commands set everything up on a fresh machine: `make demo` and `make test`. Both create and reuse .venv.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=
comma := ,

.PHONY: venv vision-msgs test test-long lint samples demo soak bench data train model eval-wide eval-extra clean

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[train,dev]'
	touch $(STAMP)

venv: $(STAMP)

## make vision-msgs: build the packaged interfaces (starmap_ros/interfaces: vision_msgs 4.1.1, tf2_msgs/TFMessage)
## into .venv where `import vision_msgs` / `import tf2_msgs` fail (no wheels exist); a system ROS install keeps
## its own. Build files go to build/.
VISION_MSGS_BUILD := build/vision_msgs
vision-msgs: venv
	@$(PY) -c "import vision_msgs.msg, tf2_msgs.msg" 2>/dev/null && echo "interfaces: already importable" \
		|| bash starmap_ros/interfaces/build_interfaces.sh $(VENV) $(VISION_MSGS_BUILD)

lint: venv
	$(VENV)/bin/ruff check starmap_ros training test launch

## make test: lint + the default test suite (everything but the `long` marker); CI runs this.
test: venv lint vision-msgs
	STARMAP_REQUIRE_VISION_MSGS=1 $(PY) -m pytest -q -m "not long" $(PYTEST_ARGS)

## make test-long: the minutes-long checks (long fuzzing and full runs).
test-long: venv vision-msgs
	$(PY) -m pytest -q -m long $(PYTEST_ARGS)

## make samples: a contact sheet of synthetic samples with keypoints and axes, docs/samples.png.
samples: venv
	$(PY) -m training.synthetic.generate --out data/synthetic/samples --train 48 --val 0 --test 0 --novel 0 --seed 7
	$(PY) -m training.contact_sheet --cache data/synthetic/samples --out docs/samples.png --n 24

## make campaign-data / campaign-train: issue 15's campaign (pretrained Lite0 encoder on procedural objects plus
## views of the table's train meshes, symmetry folded). campaign-data needs data/meshes (make meshes);
## --real-sources pins the three sources the first run's data came from (its manifest's real_models digest
## 5482b5281ce5), before FlightGear joined the table. CAMPAIGN_MINUTES is the first run's wall-clock budget.
CAMPAIGN_DATA := data/synthetic/campaign
CAMPAIGN_RUN ?= runs/lite0_c1
CAMPAIGN_MINUTES ?= 125
CAMPAIGN_FLAGS := --preset lite0_128 --batch-size 16 --workers 1 --threads 2 --optimizer adamw --lr 1e-3 \
	--warmup-steps 300 --schedule cosine --fold-symmetry --canview-weight 3 --channels-last --image-cache memmap \
	--val-samples 300 --val-every 800 --no-progress
.PHONY: campaign-data campaign-train
campaign-data: venv
	$(PY) -m training.synthetic.generate --out $(CAMPAIGN_DATA) --train 20000 --val 500 --test 1000 --novel 1000 \
		--size 256 --seed 0 --workers 2 --real-meshes data/meshes --real-split train --real-views 40 \
		--real-val-views 2 --real-sources torcs,redeclipse,morse --quiet
	$(PY) -m training.cache_memmap --data $(CAMPAIGN_DATA) --splits train val
campaign-train: campaign-data
	$(PY) -m training.train --data $(CAMPAIGN_DATA) --out $(CAMPAIGN_RUN) $(CAMPAIGN_FLAGS) \
		--time-budget-minutes $(CAMPAIGN_MINUTES) --stage-fractions 0.1,0.2,0.7 --seed 0

## make campaign-data-dense / campaign-finetune: the chain's second run. It starts from campaign-train's weights
## (--init-from) with the recipe docs/ablation.md chose (dense targets, all heads from step 0, RMSprop, CanView
## weight 10) on data regenerated with depth images and the FlightGear meshes (same seed: the same procedural
## test / novel objects as campaign-data).
CAMPAIGN_DENSE_DATA := data/synthetic/campaign_dense
CAMPAIGN2_RUN ?= runs/lite0_d1
CAMPAIGN2_MINUTES ?= 100
CAMPAIGN2_FLAGS := --preset lite0_128 --batch-size 16 --workers 1 --threads 2 --optimizer rmsprop --lr 2.5e-4 \
	--warmup-steps 300 --schedule step --lr-drop-at 0.8 --lr-drop-factor 0.1 --fold-symmetry --canview-weight 10 \
	--dense-targets on --curriculum none --channels-last --image-cache memmap \
	--val-samples 300 --val-every 800 --no-progress
.PHONY: campaign-data-dense campaign-finetune
# the train / val records' flags of the chain's data (the later data sets add to them)
CAMPAIGN_DENSE_GEN_FLAGS := --train 20000 --val 500 --size 256 --seed 0 --dense --real-meshes data/meshes \
	--real-split train --real-views 40 --real-val-views 2 --real-sources torcs,redeclipse,morse,flightgear_ai,flightgear_base
campaign-data-dense: venv
	$(PY) -m training.synthetic.generate --out $(CAMPAIGN_DENSE_DATA) $(CAMPAIGN_DENSE_GEN_FLAGS) --test 1000 \
		--novel 1000 --workers 2 --quiet
	$(PY) -m training.cache_memmap --data $(CAMPAIGN_DENSE_DATA) --splits train val
campaign-finetune: campaign-data-dense
	$(PY) -m training.train --data $(CAMPAIGN_DENSE_DATA) --out $(CAMPAIGN2_RUN) $(CAMPAIGN2_FLAGS) \
		--init-from $(CAMPAIGN_RUN)/last.pt --time-budget-minutes $(CAMPAIGN2_MINUTES) --seed 0

## make campaign-continue: one more link of the chain: campaign-finetune's recipe and data (not generated again;
## make train has just made them) for CONTINUE_MINUTES from CONTINUE_FROM's weights into CONTINUE_TO.
## campaign-finetune2 (the third run), campaign-finetune3 (the fourth) and campaign-finetune4 (the fifth, the shipped
## model) are its uses in the chain: validation still rose at each run's learning-rate drop, so the recipe had not
## converged in one sitting. campaign-finetune5 is a sixth link: run once from the imported fifth run (make
## campaign-import; 2026-12-22, docs/ablation.md "Continuing the chain on a fresh machine") it moved no held-out
## split beyond its noise (test 0.738 -> 0.741, real meshes 0.600 -> 0.579), so it was not shipped.
CAMPAIGN3_RUN ?= runs/lite0_d2
CAMPAIGN3_MINUTES ?= 100
CAMPAIGN4_RUN ?= runs/lite0_d3
CAMPAIGN4_MINUTES ?= 90
CAMPAIGN5_RUN ?= runs/lite0_d4
CAMPAIGN5_MINUTES ?= 80
CAMPAIGN6_RUN ?= runs/lite0_d5
CAMPAIGN6_MINUTES ?= 80
## campaign-finetune192 / campaign-finetune192b: the shipped chain's sixth and seventh runs, the recipe again at a
## 192 px crop (preset lite0_192, 48 x 48 output; --init-from takes the 128 px weights, the networks being fully
## convolutional): 80 min from the fifth run, then 80 min more from the sixth. On the machine that trained them the
## sixth started from make campaign-import's checkpoint of the fifth (its own checkpoint had gone with its machine).
CAMPAIGN192_FLAGS := --preset lite0_192
CAMPAIGN7_RUN ?= runs/lite0_d5_192
CAMPAIGN7_MINUTES ?= 80
CAMPAIGN8_RUN ?= runs/lite0_d6b_192
CAMPAIGN8_MINUTES ?= 80
## campaign-finetune224 / campaign-finetune224b: the shipped chain's eighth and ninth runs, the recipe at a 224 px
## crop (preset lite0_224, 56 x 56 output): 75 min from the seventh run's weights (make campaign-import's checkpoint
## of it), then 80 min more from the eighth's. The eighth alone was within its noise of the seventh on every held-out
## split; the ninth is the shipped model (docs/ablation.md, "A 224 px link", "The 224 px chain ships").
CAMPAIGN224_FLAGS := --preset lite0_224
CAMPAIGN9_RUN ?= runs/lite0_d7_224
CAMPAIGN9_MINUTES ?= 75
CAMPAIGN10_RUN ?= runs/lite0_d8_224
CAMPAIGN10_MINUTES ?= 80
## campaign-finetune224c: a third 224 px link, 80 min from the ninth run's weights (on a fresh machine, make
## campaign-import's checkpoint of it) with --augment-seed 10: every link counts epochs from 0, so with one seed
## the links had seen the same augmented views; this one sees new ones (the weights' seed and val subset unchanged).
## Ran 2026-12-23: level with the ninth on every held-out split (test 0.789 vs 0.792), not shipped (docs/ablation.md,
## "A third 224 px link, with fresh views").
CAMPAIGN11_RUN ?= runs/lite0_d9_224
CAMPAIGN11_MINUTES ?= 80
CAMPAIGN11_FLAGS := $(CAMPAIGN224_FLAGS) --augment-seed 10
# alone, campaign-continue repeats the last link; give all three to add a new one
CONTINUE_FROM ?= $(CAMPAIGN4_RUN)
CONTINUE_TO ?= $(CAMPAIGN5_RUN)
CONTINUE_MINUTES ?= $(CAMPAIGN5_MINUTES)
.PHONY: campaign-continue campaign-finetune2 campaign-finetune3 campaign-finetune4 campaign-finetune5 \
	campaign-finetune192 campaign-finetune192b campaign-finetune224 campaign-finetune224b campaign-finetune224c
## CONTINUE_EXTRA: more training.train flags for the link (the later ones win), e.g. --preset lite0_192 to
## fine-tune at a 192 px crop from a lite0_128 run.
CONTINUE_EXTRA ?=
campaign-continue: venv
	@test -f $(CAMPAIGN_DENSE_DATA)/train.jsonl || { echo "no $(CAMPAIGN_DENSE_DATA): run make campaign-data-dense"; exit 2; }
	$(PY) -m training.train --data $(CAMPAIGN_DENSE_DATA) --out $(CONTINUE_TO) $(CAMPAIGN2_FLAGS) \
		--init-from $(CONTINUE_FROM)/last.pt --time-budget-minutes $(CONTINUE_MINUTES) --seed 0 $(CONTINUE_EXTRA)
# link_data(out, generate flags): a link's train / val records (no test / novel split: those stay
# campaign-data-dense's) and their memmap cache
define link_data
	$(PY) -m training.synthetic.generate --out $(1) $(2) --test 0 --novel 0 --workers 2 --quiet
	$(PY) -m training.cache_memmap --data $(1) --splits train val
endef
# link_train(data, its make target, from run, to run, minutes, extra flags): one campaign-continue link on it
# ("+": a recursive make, also under make -n, as a literal $(MAKE) line would be)
define link_train
	@test -f $(1)/train.jsonl || { echo "no $(1): run make $(2)"; exit 2; }
	+$(MAKE) campaign-continue CAMPAIGN_DENSE_DATA=$(1) CONTINUE_FROM=$(3) CONTINUE_TO=$(4) CONTINUE_MINUTES=$(5) \
		CONTINUE_EXTRA="$(6)"
endef
## make campaign-data-extra: the chain's data with the two extra procedural categories (motorbike, train:
## training.synthetic.categories.EXTRA_CATEGORIES) in its train and val splits, for a link that tries wider
## category coverage against the novel-category aim; test and novel are campaign-data-dense's objects. The
## tenth run trained on it (docs/ablation.md, "Extra categories"), the eleventh on its campaign-data-real variant.
CAMPAIGN_EXTRA_DATA := data/synthetic/campaign_extra
CAMPAIGN_EXTRA_GEN_FLAGS := $(CAMPAIGN_DENSE_GEN_FLAGS) --extra-categories motorbike,train
.PHONY: campaign-data-extra
campaign-data-extra: venv
	$(PY) -m training.synthetic.generate --out $(CAMPAIGN_EXTRA_DATA) $(CAMPAIGN_EXTRA_GEN_FLAGS) --test 1000 \
		--novel 1000 --workers 2 --quiet
	$(PY) -m training.cache_memmap --data $(CAMPAIGN_EXTRA_DATA) --splits train val
## make campaign-extra224: the tenth run (docs/ablation.md, "The extra categories ship"): the
## ninth run's recipe on that data, 80 min from the ninth's weights (CAMPAIGN10_RUN; on a fresh machine: make
## previous-model campaign-import PREV_MODEL_COMMIT=4631679 IMPORT_MODEL=reports/previous/starmap_lite0_224.onnx
## IMPORT_OUT=runs/lite0_d8_224)
## with new augmented views.
CAMPAIGN_EXTRA_RUN ?= runs/lite0_x1_224
CAMPAIGN_EXTRA_MINUTES ?= 80
.PHONY: campaign-extra224
campaign-extra224:
	$(call link_train,$(CAMPAIGN_EXTRA_DATA),campaign-data-extra,$(CAMPAIGN10_RUN),$(CAMPAIGN_EXTRA_RUN),$(CAMPAIGN_EXTRA_MINUTES),$(CAMPAIGN224_FLAGS) --augment-seed 11)
## make campaign-data-real / campaign-real224: a link that tries a larger share of real-mesh views against the
## real-mesh aim: the extra-categories data with 100 views per training mesh instead of 40 (8200 real views of
## 28200 instead of 3280 of 23280; no test / novel split: those stay campaign-data-dense's), and the shipped
## tenth run's recipe 70 min on it from the tenth's weights (CAMPAIGN_EXTRA_RUN; on a fresh machine: make
## previous-model campaign-import IMPORT_MODEL=reports/previous/starmap_lite0_224.onnx IMPORT_OUT=runs/lite0_x1_224,
## PREV_MODEL_COMMIT's file being the tenth's). docs/ablation.md, "More real-mesh views".
CAMPAIGN_REAL_DATA := data/synthetic/campaign_real100
CAMPAIGN_REAL_RUN ?= runs/lite0_r1_224
CAMPAIGN_REAL_MINUTES ?= 70
# its train / val records' flags, shared with the GPU link (make gpu-pack)
CAMPAIGN_REAL_GEN_FLAGS := $(CAMPAIGN_EXTRA_GEN_FLAGS) --real-views 100
.PHONY: campaign-data-real campaign-real224
campaign-data-real: venv
	$(call link_data,$(CAMPAIGN_REAL_DATA),$(CAMPAIGN_REAL_GEN_FLAGS))
campaign-real224:
	$(call link_train,$(CAMPAIGN_REAL_DATA),campaign-data-real,$(CAMPAIGN_EXTRA_RUN),$(CAMPAIGN_REAL_RUN),$(CAMPAIGN_REAL_MINUTES),$(CAMPAIGN224_FLAGS) --augment-seed 12)
campaign-finetune2:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN2_RUN) CONTINUE_TO=$(CAMPAIGN3_RUN) CONTINUE_MINUTES=$(CAMPAIGN3_MINUTES)
campaign-finetune3:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN3_RUN) CONTINUE_TO=$(CAMPAIGN4_RUN) CONTINUE_MINUTES=$(CAMPAIGN4_MINUTES)
campaign-finetune4:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN4_RUN) CONTINUE_TO=$(CAMPAIGN5_RUN) CONTINUE_MINUTES=$(CAMPAIGN5_MINUTES)
campaign-finetune5:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN5_RUN) CONTINUE_TO=$(CAMPAIGN6_RUN) CONTINUE_MINUTES=$(CAMPAIGN6_MINUTES)
campaign-finetune192:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN5_RUN) CONTINUE_TO=$(CAMPAIGN7_RUN) \
		CONTINUE_MINUTES=$(CAMPAIGN7_MINUTES) CONTINUE_EXTRA="$(CAMPAIGN192_FLAGS)"
campaign-finetune192b:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN7_RUN) CONTINUE_TO=$(CAMPAIGN8_RUN) \
		CONTINUE_MINUTES=$(CAMPAIGN8_MINUTES) CONTINUE_EXTRA="$(CAMPAIGN192_FLAGS)"
campaign-finetune224:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN8_RUN) CONTINUE_TO=$(CAMPAIGN9_RUN) \
		CONTINUE_MINUTES=$(CAMPAIGN9_MINUTES) CONTINUE_EXTRA="$(CAMPAIGN224_FLAGS)"
campaign-finetune224b:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN9_RUN) CONTINUE_TO=$(CAMPAIGN10_RUN) \
		CONTINUE_MINUTES=$(CAMPAIGN10_MINUTES) CONTINUE_EXTRA="$(CAMPAIGN224_FLAGS)"
campaign-finetune224c:
	$(MAKE) campaign-continue CONTINUE_FROM=$(CAMPAIGN10_RUN) CONTINUE_TO=$(CAMPAIGN11_RUN) \
		CONTINUE_MINUTES=$(CAMPAIGN11_MINUTES) CONTINUE_EXTRA="$(CAMPAIGN11_FLAGS)"

## make campaign-data-crr / campaign-crr224: the link tried after the eleventh (not shipped), more real meshes:
## the real-views data with the 17 CRRCSim model aircraft of the table's train split added (crrcsim-data, GPL-2;
## 99 train meshes instead of 82, 9900 real views), and the shipped eleventh run's recipe 70 min on it from its
## weights (CAMPAIGN_REAL_RUN; on a fresh machine: make campaign-import). Needs make meshes with crrcsim among
## MESH_SOURCES (the default). docs/ablation.md, "More real meshes: the CRRCSim aircraft".
CAMPAIGN_CRR_DATA := data/synthetic/campaign_crr
CAMPAIGN_CRR_RUN ?= runs/lite0_c1_224
CAMPAIGN_CRR_MINUTES ?= 70
CAMPAIGN_CRR_GEN_FLAGS := $(CAMPAIGN_REAL_GEN_FLAGS) --real-sources torcs,redeclipse,morse,flightgear_ai,flightgear_base,crrcsim
.PHONY: campaign-data-crr campaign-crr224
campaign-data-crr: venv
	$(call link_data,$(CAMPAIGN_CRR_DATA),$(CAMPAIGN_CRR_GEN_FLAGS))
campaign-crr224:
	$(call link_train,$(CAMPAIGN_CRR_DATA),campaign-data-crr,$(CAMPAIGN_REAL_RUN),$(CAMPAIGN_CRR_RUN),$(CAMPAIGN_CRR_MINUTES),$(CAMPAIGN224_FLAGS) --augment-seed 13)
## make campaign-data-crr200 / campaign-crr200: the next link to try (not run yet): 200 views per real training
## mesh (the CRRCSim data's meshes; 19800 real views of 39800) and the eleventh's recipe 70 min on it from the
## eleventh's weights.
CAMPAIGN_CRR200_DATA := data/synthetic/campaign_crr200
CAMPAIGN_CRR200_RUN ?= runs/lite0_v1_224
CAMPAIGN_CRR200_GEN_FLAGS := $(CAMPAIGN_CRR_GEN_FLAGS) --real-views 200
.PHONY: campaign-data-crr200 campaign-crr200
campaign-data-crr200: venv
	$(call link_data,$(CAMPAIGN_CRR200_DATA),$(CAMPAIGN_CRR200_GEN_FLAGS))
campaign-crr200:
	$(call link_train,$(CAMPAIGN_CRR200_DATA),campaign-data-crr200,$(CAMPAIGN_REAL_RUN),$(CAMPAIGN_CRR200_RUN),$(CAMPAIGN_CRR_MINUTES),$(CAMPAIGN224_FLAGS) --augment-seed 14)

## make campaign-import: the shipped model's weights back as its run's checkpoint ($(RUN)/last.pt, with the
## config.json / summary.json its metadata holds), the BN statistics calibrated on 64 validation crops of
## campaign-data-dense (training.onnx_import): checkpoints never ship, so a fresh machine continues the chain from
## here. IMPORT_OUT moves it elsewhere, IMPORT_MODEL imports another file: the sixth run started from the fifth's
## import, make previous-model campaign-import PREV_MODEL_COMMIT=39688f5 PREV_PRESET=lite0_128
## IMPORT_MODEL=reports/previous/starmap_lite0_128.onnx IMPORT_OUT=runs/lite0_d4.
IMPORT_OUT ?= $(RUN)
IMPORT_MODEL ?= $(MODEL)
.PHONY: campaign-import
campaign-import: venv
	@test -f $(CAMPAIGN_DENSE_DATA)/val.jsonl || { echo "no $(CAMPAIGN_DENSE_DATA): run make campaign-data-dense"; exit 2; }
	$(PY) -m training.onnx_import --model $(IMPORT_MODEL) --data $(CAMPAIGN_DENSE_DATA) --samples 64 --out $(IMPORT_OUT)/last.pt

## make gpu-pack / gpu-import: a link of the chain on a GPU when one is lent (issue 15, point 5). gpu-pack writes
## gpu_pack/ (ignored; about 21 MiB: GPU_FROM's weights without the optimiser, by default the shipped RUN's, the
## train-split meshes, the shipped run's data flags and the chain's training flags): carry it to the device and run training/gpu_link.sh there (its header
## says how; one 10-minute command). gpu-import makes GPU_RUN from the files that came back (GPU_RESULTS); then
## evaluate GPU_RUN/model.onnx like any candidate (docs/ablation.md). The recipe is the chain's at a 4x batch.
GPU_FROM ?= $(RUN)
GPU_RUN ?= runs/lite0_g1_224
GPU_RESULTS ?=
GPU_FLAGS := $(CAMPAIGN2_FLAGS) --preset lite0_224 --batch-size 64 --workers 12 --threads 2 --image-cache off \
	--val-every 1000 --checkpoint-minutes 2
.PHONY: gpu-pack gpu-import
gpu-pack: venv
	$(PY) -m training.gpu_pack pack --checkpoint $(GPU_FROM)/last.pt --meshes data/meshes --data $(CAMPAIGN_REAL_DATA) \
		--generate-flags "$(CAMPAIGN_REAL_GEN_FLAGS)" --train-flags "$(GPU_FLAGS)" --out gpu_pack
gpu-import: venv
	@test -n "$(GPU_RESULTS)" || { echo "give GPU_RESULTS=<the device run's files_at folder>"; exit 2; }
	$(PY) -m training.gpu_pack import --results $(GPU_RESULTS) --pack gpu_pack --out $(GPU_RUN)

## make campaign-classifier / classifier-eval: the paper's peer baseline (direct viewpoint classifier) on the same
## Lite0 encoder, data, batch, optimiser, schedule and wall-clock budget as campaign-train; its rows join the table.
CLASSIFIER_RUN ?= runs/classifier_c1
CLASSIFIER_FLAGS := --input-size 128 --batch-size 16 --workers 1 --threads 2 --optimizer adamw --lr 1e-3 \
	--warmup-steps 300 --schedule cosine --fold-symmetry --channels-last --image-cache memmap \
	--val-samples 300 --val-every 800 --no-progress
.PHONY: campaign-classifier classifier-eval
campaign-classifier: campaign-data
	$(PY) -m training.train_classifier --data $(CAMPAIGN_DATA) --out $(CLASSIFIER_RUN) $(CLASSIFIER_FLAGS) \
		--time-budget-minutes $(CAMPAIGN_MINUTES) --seed 0
CLASSIFIER_REPORTS = $(if $(wildcard reports/classifier_fp32/report.json),reports/classifier_realmesh$(comma)reports/classifier_fp32,docs/campaign/classifier_c1)
classifier-eval: venv
	$(PY) -m training.evaluate_classifier --checkpoint $(CLASSIFIER_RUN)/last.pt --data $(CAMPAIGN_DATA) \
		--split test novel --out reports/classifier_fp32 --no-progress
	$(PY) -m training.evaluate_classifier --checkpoint $(CLASSIFIER_RUN)/last.pt --data $(REALMESH_DATA) \
		--split realmesh realmesh_novel --out reports/classifier_realmesh --latency-runs 0 --no-progress

## make data / train / model: the shipped model's recipe (see starmap_ros/models/MODEL_CARD.md) is the campaign above,
## a chain of eleven runs: campaign-train, then campaign-finetune from its weights, then campaign-finetune2 from those,
## then campaign-finetune3 from the third's and campaign-finetune4 from the fourth's (128 px), then
## campaign-finetune192 and campaign-finetune192b (192 px), then campaign-finetune224 and campaign-finetune224b (224 px),
## then campaign-extra224 (224 px, on campaign-data-extra's data with the extra categories), then campaign-real224 (on
## campaign-data-real's, with 100 views per real training mesh).
## make model exports $(RUN), quantizes it, evaluates FP32 and INT8 on the test / novel splits and FP32 on the
## real-mesh splits (make eval-realmesh's data) and FP32 with the flip test (node parameter flip_test) on test / novel,
## times them side by side with the previous shipped model
## (bench/reference; its reports by make model-reference) in the accuracy/latency table, and writes the card.
## The confidence model is fitted afterwards by make confidence.
## DATA: the chain's data from its second to its ninth run; its test and novel splits are campaign-data's objects
## (the same seed), as are campaign-data-extra's, so every model's reports compare on the same objects.
DATA := $(CAMPAIGN_DENSE_DATA)
# INT8 calibration crops: the shipped run's own train split (with the extra categories and 100 views per real mesh)
QUANT_DATA := $(CAMPAIGN_REAL_DATA)
RUN ?= $(CAMPAIGN_REAL_RUN)
# the runs of the shipped chain for the validation curves: $(RUN) and its --init-from ancestors, first run first
CHAIN_RUNS = --chain $(RUN)
MODEL := starmap_ros/models/starmap_default.onnx
# the shipped model's preset: the label of its rows in the accuracy/latency table
SHIPPED_PRESET := lite0_224
REF := bench/reference/starmap_cpu_small_v1
data: campaign-data campaign-data-dense campaign-data-extra campaign-data-real
train: campaign-train
	$(MAKE) campaign-finetune
	$(MAKE) campaign-finetune2
	$(MAKE) campaign-finetune3
	$(MAKE) campaign-finetune4
	$(MAKE) campaign-finetune192
	$(MAKE) campaign-finetune192b
	$(MAKE) campaign-finetune224
	$(MAKE) campaign-finetune224b
	$(MAKE) campaign-extra224
	$(MAKE) campaign-real224
## make model-reference: the reports of the models the table compares the new one with: the cpu_small reference
## (bench/reference) and the previous shipped model (PREV_MODEL_COMMIT's starmap_default.onnx, the tenth run at
## 224 px, taken from git history into reports/previous/: side by side with its successor on this machine).
PREV_MODEL_COMMIT ?= bb1f652
PREV_PRESET := lite0_224
PREV_LABEL := lite0_224_run10
PREV_MODEL := reports/previous/starmap_$(PREV_PRESET).onnx
.PHONY: model-reference previous-model
previous-model:
	@mkdir -p $(dir $(PREV_MODEL))
	git show $(PREV_MODEL_COMMIT):starmap_ros/models/starmap_default.onnx > $(PREV_MODEL).tmp && mv $(PREV_MODEL).tmp $(PREV_MODEL)
model-reference: venv previous-model
	$(PY) -m training.evaluate --model $(PREV_MODEL) --data $(DATA) --split test novel --out reports/prev_fp32 \
		--latency-runs 0 --no-progress
	$(PY) -m training.evaluate --model $(PREV_MODEL) --data $(REALMESH_DATA) --split realmesh realmesh_novel \
		--out reports/prev_realmesh --latency-runs 0 --no-progress
	$(PY) -m training.evaluate --model $(REF).onnx --data $(DATA) --split test novel --out reports/ref_v1_fp32 \
		--latency-runs 0 --no-progress
	$(PY) -m training.evaluate --model $(REF)_int8.onnx --data $(DATA) --split test novel --out reports/ref_v1_int8 \
		--latency-runs 0 --no-progress
	$(PY) -m training.evaluate --model $(REF).onnx --data $(REALMESH_DATA) --split test realmesh novel realmesh_novel \
		--out reports/ref_v1_realmesh --latency-runs 0 --no-progress
model: venv
	$(PY) -m training.export --checkpoint $(RUN)/last.pt --out $(MODEL)
	$(PY) -m training.quantize --model $(MODEL) --data $(QUANT_DATA) --out $(MODEL:.onnx=_int8.onnx)
	$(MAKE) model-eval
## make model-eval: make model without the export: the shipped FP32 and INT8 models' reports, then the card (after
## a decoder change, e.g. the solver's defaults; make model-reference re-evaluates the models the table compares).
.PHONY: model-eval
model-eval: venv
	$(PY) -m training.evaluate --model $(MODEL) --data $(DATA) --split test novel --out reports/model_fp32 \
		--latency-runs 50 --no-progress
	$(PY) -m training.evaluate --model $(MODEL:.onnx=_int8.onnx) --data $(DATA) --split test novel \
		--out reports/model_int8 --latency-runs 50 --no-progress
	$(PY) -m training.evaluate --model $(MODEL) --data $(REALMESH_DATA) --split test realmesh novel realmesh_novel \
		--out reports/model_realmesh --latency-runs 0 --no-progress
	$(PY) -m training.evaluate --model $(MODEL) --data $(DATA) --split test novel --out reports/model_fp32_flip \
		--flip-test --latency-runs 0 --no-progress
	$(MAKE) model-card
## make model-card: the table, the validation curve and the card from the reports make model, model-reference and
## classifier-eval wrote (no export or evaluation), then the confidence section from make confidence's reports.
## It saves the chain's record (config.json, summary.json, logs of every run of $(RUN)'s chain found here) to
## docs/campaign/ and reads runs not on this machine from there (training.run_record). The classifier's row comes
## from classifier-eval's reports when they are here, else from its record (docs/campaign/classifier_c1/report.json:
## the row of the card it was first measured for, its run having been lost with its machine).
.PHONY: model-card
model-card: venv
	$(PY) -m training.model_table --out reports/model_table --reference cpu_small_v1 \
		--model cpu_small_v1=$(REF).onnx:reports/ref_v1_realmesh,reports/ref_v1_fp32 \
		--model cpu_small_v1_int8=$(REF)_int8.onnx:reports/ref_v1_int8 \
		--model $(PREV_LABEL)=$(PREV_MODEL):reports/prev_realmesh,reports/prev_fp32 \
		--model $(SHIPPED_PRESET)=$(MODEL):reports/model_realmesh,reports/model_fp32 \
		--model $(SHIPPED_PRESET)_int8=$(MODEL:.onnx=_int8.onnx):reports/model_int8 \
		--flip-model $(SHIPPED_PRESET)_flip=$(MODEL):reports/model_fp32_flip \
		--baseline classifier_lite0_128=$(CLASSIFIER_REPORTS)
	$(PY) -m training.run_record $(CHAIN_RUNS)
	$(PY) -m training.val_curve $(CHAIN_RUNS) --out docs/val_curves.png
	$(PY) -m training.val_curve $(CHAIN_RUNS) --run $(CLASSIFIER_RUN) --out docs/val_curves_classifier.png
	$(PY) -m training.model_card --run $(RUN) --model $(MODEL) --fp32-report reports/model_fp32 \
		--int8-report reports/model_int8 --out starmap_ros/models/MODEL_CARD.md \
		--section reports/model_table/model_table.md \
		--limitation "Below the aim on every split (see Accuracy and the accuracy/latency table): a chain of eleven runs \
on 2 CPU cores (125 + 100 + 100 + 90 + 80 min at a 128 px crop, then 80 + 80 min at 192 px, then 75 + 80 + 80 + 70 \
min at 224 px, the last two with the extra categories motorbike and train, the last with 100 views per real \
training mesh instead of 40). The second (dense \
targets, all heads from step 0, RMSprop, CanView weight 10, the FlightGear meshes added) raised symmetry-aware test \
Acc@pi/6 from 0.594 to 0.658 and held-out real meshes from 0.426 to 0.551; the third, fourth and fifth, the same \
recipe again from the previous run's weights, to 0.701, 0.732 then 0.738 (Acc@pi/18 0.156 -> 0.189 -> 0.217 -> \
0.240, MedErr 21.8 -> 19.3 -> 17.4 -> 17.0 deg) and 0.562, 0.579 then 0.600, while novel categories stayed near \
0.28 (0.281 -> 0.280 -> 0.267 -> 0.285). The fifth was as precise on its own training images as on held-out \
ones (MedErr 17.1 against 17.0 deg: it underfits; a 128 px sixth link moved no split beyond its noise), so the sixth and seventh runs are the same \
recipe at a 192 px crop (a 48 x 48 peak grid; --init-from carries the weights across crop sizes): test 0.764 then \
0.757 (Acc@pi/18 0.255 -> 0.262, MedErr 17.4 -> 15.9 deg), real meshes 0.592 then 0.626, novel 0.299 then 0.311 \
(docs/ablation.md, 'The 192 px chain ships', with paired standard errors; these with the closed-form depth fit: \
the solver's refinement, docs/solver.md, lifts the seventh to test 0.771, Acc@pi/18 0.301, MedErr 15.1 deg, real \
meshes 0.633, novel 0.312). The eighth and ninth runs are the recipe at a 224 px crop (preset lite0_224, 56 x 56 \
grid; refined solver): test 0.781 then 0.792, real meshes 0.615 then 0.626, real novel meshes 0.246 then 0.271, \
novel 0.310 then 0.301; paired against the seventh the ninth gains on test (+2.1 points, SE 1.2) and real novel \
meshes (+2.9, SE 1.4), no split falls beyond its standard error, at 1.29x its cost per crop (docs/ablation.md, \
'The 224 px chain ships'). The tenth, the ninth's recipe on data with two more procedural categories (make \
campaign-data-extra campaign-extra224), learned them (symmetry-aware Acc@pi/6 on 100 renders each: motorbike 0.54 \
-> 0.78, train 0.33 -> 0.77) and, paired against the ninth, gained test Acc@pi/18 (+3.5 points, SE 1.4) and real \
novel meshes (+2.3, SE 1.4), with test Acc@pi/6 level (+0.2), novel -1.2 (SE 1.3) and real meshes -1.8 (SE 2.0; \
Acc@pi/18 -3.6, SE 2.0): docs/ablation.md, 'The extra categories ship'. The eleventh, the tenth's recipe 70 \
more minutes on that data with 100 views per real training mesh instead of 40 (make campaign-data-real \
campaign-real224), gained, paired against the tenth, on the held-out real meshes (+5.1 points, SE 1.8, to 0.659; \
Acc@pi/18 +4.1, SE 2.1) and on novel categories (+2.6, SE 1.3, to 0.315), with test level (0.794) and real novel \
meshes level at Acc@pi/6 (-0.1) but -1.7 at Acc@pi/18 (SE 0.7): docs/ablation.md, 'More real-mesh views'. These \
real-mesh figures are on the 13-mesh split; on the 15-mesh split of the table (the CRRCSim source's 2 test aircraft \
added) this model has 0.642. Validation (docs/val_curves.png; the \
later runs' validation set adds FlightGear views, so the first run's curve is not on their scale) ended the \
fine-tuning runs at 0.553, 0.570, 0.597, 0.643, 0.637, 0.637, 0.677 and 0.670 (plain; the tenth's, 0.680, on a \
validation set with the extra categories; the eleventh's, 0.670, on the same set). On the machine that trained them the \
sixth run started from make campaign-import's checkpoint of the fifth (BatchNorms re-parameterised from the \
shipped ONNX file; docs/ablation.md, 'Continuing the chain on a fresh machine'). Two more training categories (the \
tenth run) did not move the novel split, a larger share of real-mesh views (the eleventh) moved it and the real \
meshes; 17 more real aircraft (the CRRCSim link, not shipped: docs/ablation.md, 'More real meshes: the CRRCSim \
aircraft') lifted only the held-out aircraft of their own source, not the split. Real meshes of the weak \
categories (bench, cabinet, diningtable), or a larger preset on a GPU, are the next steps for the novel and \
real-mesh aims." \
		--limitation "The paper's peer baseline, a direct viewpoint classifier on the same encoder and the first run's \
data and 125-minute budget (make campaign-classifier classifier-eval; docs/val_curves_classifier.png), is now \
behind this model in test symmetry-aware Acc@pi/6 (0.745 against 0.794) and on held-out real meshes (0.546 against \
0.659 on the 13-mesh split it was measured on: its realmesh cell in the table is that split's, its run being lost, \
while this model's is the 15-mesh split's; the classifier's data had no FlightGear meshes, this model's later runs \
had), but far ahead in precision \
and on novel categories with less training (Acc@pi/18 0.526 against 0.319, MedErr 9.5 against 14.0 deg, novel \
0.459 against 0.315). StarMap's orientation comes from peaks on a 56 x 56 grid with canview and depth read at \
them and a similarity fit, each a source of error at this budget, while the classifier regresses the angles from \
the pretrained global features. The synthetic categories share one canonical frame (front -y, up z), which also \
lets it transfer to novel categories here. The node keeps StarMap (keypoints, a category-agnostic 3D interface); \
the classifier is training-only." \
		--limitation "The flip test (node parameter flip_test, the row $(SHIPPED_PRESET)_flip) adds 0.8 points of test \
Acc@pi/18 (0.327 against 0.319) and lowers MedErr (14.0 -> 13.9 deg; novel 55.0 -> 50.4 deg), leaves test \
Acc@pi/6 (0.792 against 0.794) and novel categories (0.315 both) where they are, for twice the model time: over the 4x budget per \
crop the default was chosen in (the table's row gives the ratio). It stays off by default, and the confidence file was fitted \
without it." \
		--limitation "The extra categories motorbike and train (procedural; trained on by the tenth and eleventh runs only) on \
100 held-out renders each (make eval-extra: reports/eval_extra/report.md, Table 2b): symmetry-aware Acc@pi/6 0.770, \
MedErr 15.8 deg (motorbike) and 0.780, 19.4 deg (train); the tenth run 0.780 / 20.2 deg and 0.770 / 19.3 deg; the \
ninth run, which never saw them, 0.540 and 0.330. They \
are in no test split of the tables above, which keep the objects every earlier model was measured on." \
		--limitation "Trained on procedural objects and renders of registry meshes; accuracy on real photographs is \
unmeasured (the Pascal3D+ / ObjectNet3D readers exist, the data cannot be fetched here)." \
		--limitation "Rotationally symmetric objects (bottles, round tables, boxes) have no unique azimuth. This model \
was exported without a symmetry table (training.export --symmetries), so the node publishes the estimate as solved \
(symmetry none in its outputs), not one representative; the plain metric counts the other equivalents as errors, \
the symmetry-aware one and the confidence (fitted on the symmetry-aware error) do not." \
		--limitation "Without camera_info (or assumed_hfov_deg) the crop is affine and the rotation the crop's view-frame \
rotation: objects far off the optical axis of a wide-angle camera carry an extra error of up to the off-axis angle. \
With camera_info the perspective crop removes it (docs/perspective.md), but the model never saw wide-angle cameras \
in training."
	$(if $(wildcard reports/confidence/starmap_default_int8.json),$(PY) -m training.model_card --update-confidence \
		starmap_ros/models/MODEL_CARD.md --confidence-report reports/confidence/starmap_default.json \
		--confidence-report reports/confidence/starmap_default_int8.json,@echo "no confidence reports: run make confidence")

## make eval-extra: the shipped model on 100 renders each of the 13 trained categories, the extra ones (motorbike,
## train) included: the val split of a fresh seed (docs/ablation.md, "Extra categories"); reports/eval_extra
## (report.md, Table 2b per category). About 2 min on 2 cores.
EXTRA_EVAL_DATA := data/synthetic/extra_eval
.PHONY: eval-extra
eval-extra: venv
	test -f $(EXTRA_EVAL_DATA)/val.jsonl || $(PY) -m training.synthetic.generate --out $(EXTRA_EVAL_DATA) --train 0 \
		--val 1300 --test 0 --novel 0 --size 256 --seed 41 --extra-categories motorbike,train --workers 2 --quiet
	$(PY) -m training.evaluate --model $(MODEL) --data $(EXTRA_EVAL_DATA) --split val --out reports/eval_extra \
		--latency-runs 0 --no-progress

## make eval-wide: the shipped model on off-centre wide-angle synthetic scenes vs centred ones (docs/perspective.md).
## Three 600-object test sets with one seed: centred (the default generator), wide-angle centred (40-100 deg,
## offset 0: the control) and wide-angle off-centre; the wide one is evaluated with the perspective crop (the
## records' cameras) and with the affine crop. Reports in reports/eval_wide/. About 2 min on 2 cores.
WIDE_DATA := data/eval_wide
WIDE_REPORTS := reports/eval_wide
WIDE_GEN := $(PY) -m training.synthetic.generate --train 0 --val 0 --test 600 --novel 0 --size 256 --seed 21 \
	--workers 2 --quiet
WIDE_EVAL := $(PY) -m training.evaluate --model $(MODEL) --split test --latency-runs 0 --no-progress
eval-wide: venv
	$(WIDE_GEN) --out $(WIDE_DATA)/centred
	$(WIDE_GEN) --out $(WIDE_DATA)/wide_centred --wide-fov-deg 40 100 --wide-offset 0
	$(WIDE_GEN) --out $(WIDE_DATA)/wide --wide-fov-deg 40 100
	$(WIDE_EVAL) --data $(WIDE_DATA)/centred --out $(WIDE_REPORTS)/centred
	$(WIDE_EVAL) --data $(WIDE_DATA)/wide_centred --out $(WIDE_REPORTS)/wide_centred
	$(WIDE_EVAL) --data $(WIDE_DATA)/wide --out $(WIDE_REPORTS)/wide
	$(WIDE_EVAL) --data $(WIDE_DATA)/wide --crop affine --out $(WIDE_REPORTS)/wide_affine

## make confidence: the orientation-confidence models shipped beside the ONNX models (issue 17). Held-out renders
## (seeds 11, 12 and 13, never the training seed 0): the val splits fit (logistic, then isotonic + covariance, on
## all of them), the novel objects of seed 13 fit the unseen-category offset, test and novel (seed 11) measure;
## figures per split in reports/confidence/ and in each JSON's info.metrics.
.PHONY: confidence confidence-data confidence-ablation filter-eval
CONF_DATA := data/confidence
CONF_FIT := data/confidence_fit
CONF_FIT_NOVEL := data/confidence_fit_novel
CONF_SPLITS := --data $(CONF_FIT) $(CONF_FIT_NOVEL) $(CONF_DATA) --split val test novel --fit-splits val \
	--fit-data $(CONF_FIT_NOVEL) --calib-fraction 0 --seed 0
confidence-data: venv
	$(PY) -m training.synthetic.generate --out $(CONF_DATA) --train 0 --val 600 --test 600 --novel 400 \
		--size 256 --seed 11 --workers 2
	$(PY) -m training.synthetic.generate --out $(CONF_FIT) --train 0 --val 2400 --test 0 --novel 0 \
		--size 256 --seed 12 --workers 2
	$(PY) -m training.synthetic.generate --out $(CONF_FIT_NOVEL) --train 0 --val 0 --test 0 --novel 400 \
		--size 256 --seed 13 --workers 2
confidence: confidence-data
	mkdir -p reports/confidence
	for m in starmap_default starmap_default_int8; do \
		$(PY) -m training.confidence_data --model starmap_ros/models/$$m.onnx $(CONF_SPLITS) \
			--out $(CONF_DATA)/$$m.npz && \
		$(PY) -m training.calibrate --features $(CONF_DATA)/$$m.npz --out starmap_ros/models/$$m.confidence.json \
			--plot reports/confidence/$$m.png > reports/confidence/$$m.json || exit 1; \
	done
	cp reports/confidence/starmap_default.png docs/confidence_reliability.png
	$(PY) -m training.model_card --update-confidence starmap_ros/models/MODEL_CARD.md \
		--confidence-report reports/confidence/starmap_default.json \
		--confidence-report reports/confidence/starmap_default_int8.json

## make solver-grid: the grid the depth solver's refinement defaults (core.depth_refine: depth_weight,
## refine_max_deg) were chosen on: make confidence's fit renders (seen categories seed 12, novel seed 13), never the
## splits the card reports; reports/solver_grid/grid.md, grid.png (docs/solver.md). About 1 min after the data.
.PHONY: solver-grid
solver-grid: confidence-data
	$(PY) -m training.solver_grid --model $(MODEL) --seen $(CONF_FIT):val --novel $(CONF_FIT_NOVEL):novel \
		--out reports/solver_grid --no-progress
	cp reports/solver_grid/grid.png docs/solver_grid.png

## make solver-compare: the shipped model with the refinement (make model-eval's reports) against the closed-form
## fit (--depth-weight 1) on the card's splits, paired (training.compare_reports, Acc@pi/6 and Acc@pi/18):
## reports/solver_compare_pi6.md, reports/solver_compare_pi18.md (docs/solver.md). About 3 min on 2 cores.
.PHONY: solver-compare
solver-compare: venv
	$(PY) -m training.evaluate --model $(MODEL) --data $(DATA) --split test novel --depth-weight 1 \
		--out reports/model_fp32_closed_form --latency-runs 0 --no-progress
	$(PY) -m training.evaluate --model $(MODEL) --data $(REALMESH_DATA) --split test realmesh novel realmesh_novel \
		--depth-weight 1 --out reports/model_realmesh_closed_form --latency-runs 0 --no-progress
	for t in 30 10; do \
		$(PY) -m training.compare_reports --threshold-deg $$t --out reports/solver_compare_pi$$((180 / t)).md \
			--base reports/model_fp32_closed_form --candidate reports/model_fp32 \
			--base reports/model_realmesh_closed_form --candidate reports/model_realmesh || exit 1; \
	done

## make confidence-ablation: candidate confidence features (leave-one-out jackknife of the fit, its first-order
## rotation sigma, the flip test's disagreement) added to the shipped ones on make confidence's objects and fit;
## AUROC / ECE per split in reports/confidence_ablation.md (docs/ablation.md). About 4 min on 2 cores.
## ABLATION_MODEL: the model whose features are tried (docs/ablation.md measured the fifth run's:
## make previous-model confidence-ablation ABLATION_MODEL=$(PREV_MODEL)).
ABLATION_MODEL ?= $(MODEL)
confidence-ablation: confidence-data
	$(PY) -m training.confidence_ablation --model $(ABLATION_MODEL) $(CONF_SPLITS) \
		--out $(CONF_DATA)/ablation.npz --report reports/confidence_ablation.md

## make filter-eval: the temporal filter (temporal_filter none vs so3) on rendered orbit and turn sequences;
## MedErr, Acc@pi/6 and frame-to-frame jitter in reports/filter/filter.md and filter.json. Seeds 10-15: the gain
## default (core.so3_filter.FilterConfig) was chosen on seeds 0-2.
filter-eval: venv
	$(PY) -m training.filter_eval --out reports/filter --kinds orbit turn --seeds 10 11 12 13 14 15 --frames 40

## make filter-grid: the grid the filter's defaults (core.so3_filter.FilterConfig) were chosen on: gain x velocity
## gain x follow angle on the tuning seeds 0-2 (reports/filter_grid/grid.md), then a 3x faster turn and orbit
## (reports/filter_grid_fast/grid.md) to check the smoother settings still follow. About 4 min on 2 cores.
.PHONY: filter-grid
filter-grid: venv
	$(PY) -m training.filter_grid --out reports/filter_grid --seeds 0 1 2 --frames 40
	$(PY) -m training.filter_grid --out reports/filter_grid_fast --seeds 0 1 2 --frames 40 --turn-deg 270 \
		--arc-deg 120 --gains 0.2 0.3 0.5 --velocity-gains 0.02 0.05 0.2 --follow-degs 12 30 45

## make filter-bags: the temporal filter on two demo bags (orbit: camera around 3 still objects; turn: still camera,
## one object turning 90 deg), seed 10, 40 frames at 10 Hz, 320x240, each through starmap-bag run (temporal_filter
## none and so3, use_camera_info true) and starmap-bag eval; table in reports/filter_bags/filter_bags.md.
.PHONY: filter-bags
filter-bags: venv vision-msgs
	$(PY) -m training.filter_bags --out reports/filter_bags --work data/filter_bags --seed 10 --frames 40 \
		--rate 10 --width 320 --height 240 --threads 1

## make ablation: issue 13's training levers at equal wall-clock budget (training/ablation.sh; docs/ablation.md).
## ABLATION_MINUTES per run (default 5), ABLATION_RUNS to pick runs (default: all of the script's list).
ABLATION_MINUTES ?= 5
ABLATION_RUNS ?=
.PHONY: ablation
ablation: venv
	MINUTES=$(ABLATION_MINUTES) PY=$(PY) bash training/ablation.sh $(ABLATION_RUNS)

## make meshes: real registry meshes (issue 15): apt-get download torcs-data, redeclipse-data (nieb, CC0),
## morse-simulator-data, flightgear-data-ai (30 aircraft), flightgear-data-base (cars, buses, boats; 1.34 GB) and
## crrcsim-data (19 model aircraft)
## (no install), extract only the needed files, convert with assimp (installs assimp-utils when missing),
## normalise to the canonical frame from training/meshes/models.csv, snap keypoints; writes data/meshes/ (obj/,
## models.jsonl, every source's entries kept) and the contact sheets docs/meshes_<source>.png. Needs root (or
## sudo) for apt.
MESH_SOURCES ?= torcs,redeclipse,morse,flightgear_ai,flightgear_base,crrcsim
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
.PHONY: meshes
meshes: venv
	@command -v assimp >/dev/null || { $(SUDO) apt-get update && $(SUDO) apt-get install -y assimp-utils; }
	@ls data/meshes/debs/*.deb >/dev/null 2>&1 || $(SUDO) apt-get update
	$(PY) -m training.meshes --out data/meshes --sources $(MESH_SOURCES) --sheets docs

## make eval-realmesh: the shipped model on renders of held-out real meshes (issue 15; docs/realmesh.md). Renders
## the table's test meshes of seen categories (realmesh) and every mesh of a novel category (realmesh_novel), 30
## random views each, with the generator's randomisation, beside procedural test / novel splits of the same seed
## and size (15 and 31 meshes x 30 views); evaluates all four (reports/eval_realmesh/report.md) and writes the
## per-mesh figures with mesh-clustered standard errors (realmesh_meshes.md). About 2 min on 2 cores. The split
## grew with the crrcsim source (2 test aircraft): the 13-mesh split of the earlier figures is REALMESH_SOURCES=
## torcs,redeclipse,morse,flightgear_ai,flightgear_base REALMESH_DATA=data/eval_realmesh REALMESH_TEST=390.
REALMESH_SOURCES ?= $(MESH_SOURCES)
REALMESH_DATA ?= data/eval_realmesh15
REALMESH_TEST ?= 450
REALMESH_REPORTS := reports/eval_realmesh
.PHONY: eval-realmesh eval-realmesh-data
eval-realmesh: eval-realmesh-data
	$(PY) -m training.evaluate --model $(MODEL) --data $(REALMESH_DATA) --split test realmesh novel realmesh_novel \
		--out $(REALMESH_REPORTS) --latency-runs 0 --no-progress
	$(PY) -m training.realmesh_summary --report $(REALMESH_REPORTS) --data $(REALMESH_DATA)
	$(PY) -m training.confidence_data --model $(MODEL) --data $(REALMESH_DATA) --split realmesh realmesh_novel \
		--fit-splits --seed 0 --out $(REALMESH_DATA)/confidence_fp32.npz
	$(PY) -m training.calibrate --features $(REALMESH_DATA)/confidence_fp32.npz \
		--measure $(MODEL:.onnx=.confidence.json) --plot $(REALMESH_REPORTS)/confidence.png \
		> $(REALMESH_REPORTS)/confidence.json
## make eval-realmesh-data: only the renders (data/eval_realmesh15), reused while the table's meshes stay the same
eval-realmesh-data: meshes
	$(PY) -m training.synthetic.generate --out $(REALMESH_DATA) --train 0 --val 0 --test $(REALMESH_TEST) \
		--novel 930 --real-meshes data/meshes --real-split test --real-sources $(REALMESH_SOURCES) --real-views 30 \
		--seed 31 --workers 2 --quiet

## make bench: the benchmark suite; writes BENCHMARKS.md (and bench_out/benchmarks.json). With the training
## data present (make data) it also measures the shipped model's FP32 vs INT8 accuracy.
bench: venv
	$(PY) -m bench.run $(if $(wildcard $(DATA)/test.jsonl),--accuracy-data $(DATA),)

## make demo: generate the demo bag, run the shipped model over it, evaluate, tune the threshold, write a report.
DEMO := data/demo
demo: venv vision-msgs
	$(PY) -m training.demo_bag --out $(DEMO)/demo_bag --storage mcap --seconds 5 --rate 10 --seed 0 --overwrite
	$(VENV)/bin/starmap-bag run $(DEMO)/demo_bag --out $(DEMO)/run --params config/starmap.yaml --overwrite
	$(VENV)/bin/starmap-bag eval $(DEMO)/run --gt $(DEMO)/demo_bag
	$(VENV)/bin/starmap-bag tune $(DEMO)/demo_bag --gt $(DEMO)/demo_bag --param peak_threshold=0.01:0.5:0.01 \
		--metric acc_pi6 --params config/starmap.yaml --out $(DEMO)/tune --overwrite
	$(PY) -m starmap_ros.bag.demo_report --bag $(DEMO)/demo_bag --run $(DEMO)/run --tune $(DEMO)/tune --out reports/demo

## make soak: drive the real node over DDS with 640x480 images at 30 Hz, 5 boxes each; report in reports/soak/.
## SOAK_SECONDS, SOAK_RATE (frames/s) and SOAK_OUT override, e.g. make soak SOAK_RATE=10 SOAK_OUT=reports/soak_10hz
SOAK_SECONDS ?= 60
SOAK_RATE ?= 30
SOAK_OUT ?= reports/soak
soak: venv
	$(PY) -m starmap_ros.tools.soak --seconds $(SOAK_SECONDS) --rate $(SOAK_RATE) --out $(SOAK_OUT)

clean:
	rm -rf build install log .pytest_cache .ruff_cache
