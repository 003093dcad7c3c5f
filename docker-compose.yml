# pandr as three services: the training server (SQLite in a volume), a client, and an optional Ray head.
#   docker compose up server                      # the server on :8000
#   docker compose run --rm client collect --domain swimmer-fluid --preset quick
#   docker compose --profile ray up ray-head      # a Ray head for `--executor ray`
x-token: &token
  PANDR_TOKEN: ${PANDR_TOKEN:-change-me}

services:
  server:
    build: .
    image: pandr:latest
    command: ["server", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *token
      PANDR_DATA_DIR: /data
    volumes:
      - pandr-data:/data
    ports:
      - "8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import httpx; httpx.get('http://127.0.0.1:8000/ready').raise_for_status()"]
      interval: 10s
      timeout: 5s
      retries: 5

  client:
    image: pandr:latest
    entrypoint: ["client"]
    command: ["domains"]
    environment:
      <<: *token
      PANDR_SERVER: http://server:8000
      PANDR_RAY_ADDRESS: ${PANDR_RAY_ADDRESS:-}
    depends_on:
      server:
        condition: service_healthy

  ray-head:
    image: pandr:latest
    profiles: ["ray"]
    entrypoint: ["ray"]
    command: ["start", "--head", "--block", "--port=6379", "--num-cpus=2", "--include-dashboard=false"]
    ports:
      - "6379:6379"

volumes:
  pandr-data:
