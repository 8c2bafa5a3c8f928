#!/usr/bin/env bash
# issue 11's last unmeasured lever: the action's scale at psi's input (model.action_scale)
set -euo pipefail
S=/work/main/.venv/bin/sampo
R=/work/runs
cd /work/main
date -u +"start %FT%TZ"
OMP_NUM_THREADS=2 $S collect pusht --out $R/qa/data --preset pusht-quick --quiet
date -u +"collected %FT%TZ"
OMP_NUM_THREADS=2 $S train-tokenizer --data $R/qa/data --out $R/qa/tokenizer --preset pusht-quick --quiet
date -u +"tokenizer %FT%TZ"
OMP_NUM_THREADS=2 $S encode --data $R/qa/data --tokenizer $R/qa/tokenizer --out $R/qa/latents --quiet
date -u +"encoded %FT%TZ"
train() {  # NAME OVERRIDES...
  local name=$1; shift
  OMP_NUM_THREADS=1 $S train --data $R/qa/data --out $R/$name --preset pusht-quick \
    --tokenizer $R/qa/tokenizer --cache $R/qa/latents --quiet \
    train.steps=1000 train.time_budget_minutes=0 "$@" > $R/$name.log 2>&1
  date -u +"trained $name %FT%TZ"
  OMP_NUM_THREADS=1 $S eval $R/$name/model --data $R/qa/data --latents $R/qa/latents \
    --out $R/$name-eval --quiet > $R/$name-eval.log 2>&1
  date -u +"evaluated $name %FT%TZ"
}
train as1 &
train as3 model.action_scale=3 &
wait
date -u +"done %FT%TZ"
