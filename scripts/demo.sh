#!/usr/bin/env bash
# `make demo`: the main job on the embedded default (SQLite, local processes).
# Starts a server on loopback; per domain (swimmer-fluid, then spaceship-charge, where the
# variant decides which policy is right) collects the `quick` preset, tunes pandr-c's
# adaptation settings on held-out train variants and trains the final model (`client tune`),
# runs `client run --baselines --verify 2` on every test variant (the tuned rule's choice is
# checked against the probe collector by 2 + 2 rollouts) and prints probe collector, blind
# and perfect pick among the training collectors, the rule's choice unchecked and the
# adapted return; stops the server.
set -euo pipefail

DOMAINS=${DOMAINS:-${DOMAIN:-swimmer-fluid spaceship-charge}}
DATA_DIR=${PANDR_DEMO_DIR:-./pandr-data/demo}
TRAIN_PRESET=${TRAIN_PRESET:-quick}
VERIFY_EPISODES=${VERIFY_EPISODES:-2}
PORT=${PANDR_DEMO_PORT:-$(python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
export PANDR_TOKEN=${PANDR_TOKEN:-$(python -c 'import secrets; print(secrets.token_hex(16))')}
export PANDR_SERVER="http://127.0.0.1:${PORT}"
export PANDR_CACHE_DIR="${DATA_DIR}/client-cache"
mkdir -p "${DATA_DIR}"
started=$(date +%s)

PANDR_DATA_DIR="${DATA_DIR}/server" server serve --host 127.0.0.1 --port "${PORT}" \
  > "${DATA_DIR}/server.log" 2>&1 &
server_pid=$!
trap 'kill ${server_pid} 2>/dev/null || true; wait ${server_pid} 2>/dev/null || true' EXIT
for _ in $(seq 1 200); do
  curl -fsS "${PANDR_SERVER}/ready" > /dev/null 2>&1 && break
  kill -0 ${server_pid} 2>/dev/null || { cat "${DATA_DIR}/server.log"; exit 1; }
  sleep 0.2
done
echo "pandr server on ${PANDR_SERVER} (data in ${DATA_DIR}/server, log ${DATA_DIR}/server.log)"

demo_domain() {
  local domain=$1 dataset="$1-quick" model results
  client collect --domain "${domain}" --preset quick
  client tune --domain "${domain}" --dataset "${dataset}" --algo pandr-c \
    --preset "${TRAIN_PRESET}" --episodes 2 --probes 2 --folds 1 --grid small \
    --json > "${DATA_DIR}/${domain}-tune.json"
  model=$(python -c 'import json,sys; print(json.load(open(sys.argv[1]))["final_model"])' \
    "${DATA_DIR}/${domain}-tune.json")
  python -c 'import json,sys; t=json.load(open(sys.argv[1])); print("pandr-c model", t["final_model"], "adaptation settings chosen on train variants", t["validation_variants"], ":", t["chosen"])' \
    "${DATA_DIR}/${domain}-tune.json"
  results="${DATA_DIR}/${domain}-runs.jsonl"
  : > "${results}"
  for variant in $(client domains --json | python -c 'import json,sys; d={x["name"]: x for x in json.load(sys.stdin)}; print(" ".join(map(str, d[sys.argv[1]]["test_variants"])))' "${domain}"); do
    client run --domain "${domain}" --variant "${variant}" --model "${model}" --episodes 2 \
      --verify "${VERIFY_EPISODES}" --baselines --json >> "${results}"
  done
  python scripts/demo_table.py "${results}" "$(( $(date +%s) - started ))"
}

for domain in ${DOMAINS}; do
  demo_domain "${domain}"
done
