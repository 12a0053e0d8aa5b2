# dfl: common commands. `make test` is what CI runs.
PY      := .venv/bin/python
TORCH   := torch==2.13.0
STAMP   := .venv/.installed

.PHONY: setup test test-fast faults demo gaia nws sfl table table-real overlays bench bench-convergence bench-links bench-comm bench-throughput bench-scale bench-exchange bench-overlays clean

setup: $(STAMP)

$(STAMP): pyproject.toml src/dfl/_xxh3.c
	python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	# Pin torch first: the CPU wheel lies on this disk; an unpinned torch pulls a CUDA build.
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet -e '.[test,plot]'
	touch $(STAMP)

## the whole suite, multi-process runs included (what CI runs)
test: setup
	$(PY) -m pytest -q

## unit tests only: no torchrun runs
test-fast: setup
	$(PY) -m pytest -q -m "not slow"

## fault drills on real torchrun runs: SIGKILL + resume, --max-restarts, SIGSTOP, poisoned messages
faults: setup
	$(PY) -m pytest -q tests/faults tests/test_dpasgd.py -k "faults or poisoned"

## 11 silos on gaia, 64x64 synthetic frames, a few minutes on 2 cores
demo: setup
	$(PY) -m dfl.cli run launch/demo.yaml

## the paper's settings at full size (for machines with cores to spare)
gaia: setup
	$(PY) -m dfl.cli run launch/gaia.yaml

nws: setup
	$(PY) -m dfl.cli run launch/nws.yaml

## server-based FL on gaia (a server plus 11 clients)
sfl: setup
	$(PY) -m dfl.cli sfl launch/gaia_sfl.yaml

## the learning-method comparison table on the synthetic set (results/table.md)
table: setup
	$(PY) -m dfl.data.synth --out data/synth-64-11 --silos 11 --frames 300 --size 64 --seed 0 --test-frames 400
	$(PY) -m dfl.experiments table --data data/synth-64-11 --format synth --out results \
		--set data.synth_frames=300 --set data.synth_test_frames=400

## the same table on real Udacity frames (results/real/table.md); REAL=your/recordings to use others
REAL ?= ../shared/data/udacity_hmb3_dev
table-real: setup
	$(PY) -m dfl.experiments table --data $(REAL) --format dronet --out results/real

## overlay designs and cycle times for gaia and nws
overlays: setup
	$(PY) -m dfl.overlay --topology gaia --model fadnet
	$(PY) -m dfl.overlay --topology nws --model fadnet

## benchmarks: about 75 minutes on 2 cores; writes bench/results.md
bench: bench-convergence bench-links bench-comm bench-throughput bench-scale bench-exchange bench-overlays
	$(PY) -m dfl.bench.report bench

## time to accuracy: ring vs multigraph, float32 vs bf16 messages, on gaia and nws (about 50 minutes)
bench-overlays: setup
	$(PY) -m dfl.bench.overlays --topologies gaia,nws --rounds 150 --eval-every 10 --out bench/overlays
	-cp bench/overlays/overlays.png docs/overlays.png

bench-convergence: setup
	$(PY) -m dfl.bench.convergence --rounds 120 --out bench/convergence
	cp bench/convergence/convergence.png docs/convergence.png

## measured time per round against the Karp cycle time, every design
bench-links: setup
	$(PY) -m dfl.bench.links --topology gaia --designs ring,mst,mbst,star,complete --rounds 30 --out bench/links-gaia.json
	$(PY) -m dfl.bench.links --topology nws --designs ring,mst,mbst,star,complete --rounds 30 --out bench/links-nws.json

bench-comm: setup
	$(PY) -m dfl.bench.comm --topologies gaia,nws --designs ring,complete --rounds 30 --out bench/comm.json

bench-throughput: setup
	$(PY) -m dfl.bench.throughput --topology gaia --rounds 30 --out bench/throughput.json

bench-scale: setup
	$(PY) -m dfl.bench.scale --topologies gaia,nws,geant --out bench/scale.json

## Mixer.mix_ against a bare gloo exchange of the same FADNet 200x200 buffer, 11 silos on gaia, links off;
## three federations, each checksum reported from the median one (about 2 minutes)
bench-exchange: setup
	$(PY) -m dfl.bench.exchange --topology gaia --designs ring --rounds 100 --repeats 3 --out bench/exchange.json

clean:
	rm -rf .venv .pytest_cache .hypothesis
