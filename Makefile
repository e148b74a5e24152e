# Thin targets: each calls the `pickalo` command line. Pass recipe overrides as make
# variables, e.g. `make object OBJ=part.stl units=mm force=symmetry`.
SHELL := /bin/bash
VENV := .venv
PICKALO := $(VENV)/bin/pickalo
PY := $(VENV)/bin/python

# Overrides taken from the make command line (never from the environment).
args = $(foreach v,$(1),$(if $(filter command line,$(origin $(v))),$(v)=$($(v))))

.PHONY: help setup object parts sim run report eval test test-fast bench

help:
	@echo "make setup | object [OBJ=part.stl] | run out=DIR | report RUNS=\"DIR ...\" | eval DATA=<bop root> out=DIR | test | bench [ONLY=name]"

setup:
	@bash scripts/setup.sh

object:
	$(PICKALO) object $(if $(OBJ),obj=$(OBJ)) $(call args,name units profile force seed) $(ARGS)

parts:
	$(PICKALO) parts $(call args,out)

# make sim bundle=bundles/<name> out=DIR [parts=N] [seed=S]: a simulated bin, its camera streams and scene.json
sim:
	$(PICKALO) sim $(call args,bundle out parts seed) $(ARGS)

# make run [cell=sim] [bundle=...] [minutes=M] [parts=N] [buffer=on|off] [depth=raw|sgbm] [masked=on|off] [recheck=on|off] [segmenter=maskrcnn|oracle] [poses=estimator|oracle] out=DIR
# Without bundle=, sample part B is onboarded first (cached after the first time; the quick profile).
run:
	$(if $(bundle),,@test -f work/parts/part_b.stl || $(PICKALO) parts)
	$(if $(bundle),,$(PICKALO) object obj=work/parts/part_b.stl)
	$(PICKALO) run $(call args,cell bundle minutes parts buffer depth masked recheck segmenter poses seed out) $(ARGS)

# make report RUNS="runs/a runs/b" [out=report.png] [window=5] [minutes=M]
report:
	$(PICKALO) report $(RUNS) $(call args,out window minutes)

# make eval DATA=<bop root> [sensor=xyz] [obj=10] [buffer=on|off|both] [segmenter=maskrcnn|oracle] out=DIR
eval:
	$(PICKALO) eval $(if $(DATA),data=$(DATA)) $(call args,sensor obj buffer segmenter out split scenes views bundle_dir) $(ARGS)

test:
	$(PY) -m pytest -n 2 --dist loadgroup tests $(ARGS)

test-fast:
	$(PY) -m pytest -n 2 --dist loadgroup -m "not slow" tests $(ARGS)

# Each bench/*.py prints its figures; ONLY=grasps runs bench/grasps.py alone; RUN=DIR: the run bench/replan.py plans again
# and bench/early_exits.py plans in the truth; bench/detector_recall.py renders its views again.
bench:
	@set -e; for f in $(if $(ONLY),bench/$(ONLY).py,bench/*.py); do echo "== $$f"; RUN=$(RUN) $(PY) $$f; done
