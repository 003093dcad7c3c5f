#!/usr/bin/env bash
# `make demo`: the main job on the embedded default (SQLite, local processes).
# Starts a server on loopback, collects the `quick` preset for one domain, trains PAnDR,
# runs `client run` on every test variant, prints probe vs adapted returns, stops the server.
set -euo pipefail

DOMAIN=${DOMAIN:-swimmer-fluid}
DATA_DIR=${PANDR_DEMO_DIR:-./pandr-data/demo}
TRAIN_PRESET=${TRAIN_PRESET:-quick}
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

client collect --domain "${DOMAIN}" --preset quick
dataset="${DOMAIN}-quick"
client train --domain "${DOMAIN}" --dataset "${dataset}" --algo pandr --preset "${TRAIN_PRESET}" \
  --json > "${DATA_DIR}/model.json"
model=$(python -c 'import json,sys; print(json.load(open(sys.argv[1]))["id"])' "${DATA_DIR}/model.json")
echo "trained PAnDR model ${model}"

results="${DATA_DIR}/runs.jsonl"
: > "${results}"
for variant in $(client domains --json | python -c 'import json,sys; d={x["name"]: x for x in json.load(sys.stdin)}; print(" ".join(map(str, d[sys.argv[1]]["test_variants"])))' "${DOMAIN}"); do
  client run --domain "${DOMAIN}" --variant "${variant}" --model "${model}" --episodes 3 --json \
    >> "${results}"
done
python scripts/demo_table.py "${results}" "$(( $(date +%s) - started ))"
