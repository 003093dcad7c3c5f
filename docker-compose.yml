# pandr in containers, every service on the one image the Dockerfile builds
# (docs/operations.md, "Containers").
#   docker compose up server                      # the server on :8000, SQLite in a volume
#   docker compose run --rm client collect --domain swimmer-fluid --preset quick
# Profile "ray": a Ray head, and a client that collects on it through Ray Client.
#   export RAY_AUTH_TOKEN=$(openssl rand -hex 32)
#   docker compose --profile ray up -d server ray-head
#   docker compose --profile ray run --rm ray-client --domain spaceship-charge --preset smoke
# With PANDR_RAY_ADDRESS=ray://ray-head:10001 exported, the server trains its jobs on the
# head too (start ray-head first: the server connects while it starts).
# Profile "postgres": two server replicas on one Postgres and one data volume.
#   POSTGRES_PASSWORD=$(openssl rand -hex 16) docker compose --profile postgres up server-a server-b
x-pandr: &pandr
  build: .
  image: pandr:latest

x-token: &token
  PANDR_TOKEN: ${PANDR_TOKEN:-change-me}

x-ready: &ready
  test: ["CMD", "python", "-c", "import httpx; httpx.get('http://127.0.0.1:8000/ready').raise_for_status()"]
  interval: 10s
  timeout: 5s
  retries: 5

x-replica: &replica
  <<: *pandr
  profiles: ["postgres"]
  command: ["server", "serve", "--host", "0.0.0.0", "--port", "8000"]
  environment:
    <<: *token
    PANDR_DATA_DIR: /data
    PANDR_DATABASE_URL: postgresql://pandr:${POSTGRES_PASSWORD:-change-me}@postgres:5432/pandr
  volumes:
    - pandr-replicas-data:/data
  healthcheck: *ready
  depends_on:
    postgres:
      condition: service_healthy

services:
  server:
    <<: *pandr
    command: ["server", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *token
      PANDR_DATA_DIR: /data
      PANDR_RAY_ADDRESS: ${PANDR_RAY_ADDRESS:-}  # empty: local worker processes
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:-change-me-ray}
    volumes:
      - pandr-data:/data
    ports:
      - "8000:8000"
    healthcheck: *ready

  client:
    <<: *pandr
    entrypoint: ["client"]
    command: ["domains"]
    environment:
      <<: *token
      PANDR_SERVER: http://server:8000
    depends_on:
      server:
        condition: service_healthy

  ray-head:
    <<: *pandr
    profiles: ["ray"]
    entrypoint: ["ray"]
    command: ["start", "--head", "--block", "--port=6379", "--ray-client-server-port=10001",
              "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats"]
    environment:
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:-change-me-ray}
    volumes:
      - pandr-data:/data  # the server's: its training tasks write the store and checkpoints
    shm_size: "2gb"  # Ray's object store lives in /dev/shm (64 MB by default)
    ports:
      - "10001:10001"

  # `client collect --executor ray` on the head: compose puts PANDR_RAY_ADDRESS into the
  # command line (default: this file's head).
  ray-client:
    <<: *pandr
    profiles: ["ray"]
    entrypoint: ["client", "collect", "--executor", "ray",
                 "--ray-address", "${PANDR_RAY_ADDRESS:-ray://ray-head:10001}"]
    command: ["--domain", "spaceship-charge", "--preset", "smoke"]
    environment:
      <<: *token
      PANDR_SERVER: http://server:8000
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:-change-me-ray}
    depends_on:
      server:
        condition: service_healthy
      ray-head:
        condition: service_started

  postgres:
    image: postgres:15
    profiles: ["postgres"]
    environment:
      POSTGRES_USER: pandr
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-change-me}
      POSTGRES_DB: pandr
    volumes:
      - pandr-postgres:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "pandr", "-d", "pandr"]
      interval: 5s
      timeout: 5s
      retries: 10

  server-a:
    <<: *replica
    ports:
      - "8001:8000"

  server-b:
    <<: *replica
    ports:
      - "8002:8000"

volumes:
  pandr-data:
  pandr-replicas-data:
  pandr-postgres:
