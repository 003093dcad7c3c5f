# One image for every service of docker-compose.yml: the server, the client, a Ray head.
# The dependencies go in a layer of their own, before the source, so that a change of the
# source rebuilds only the layers after it (docs/operations.md, "Containers").

# The requirements, from pyproject.toml alone (scripts/requirements.py). Only their list
# travels on: a change of pyproject.toml that leaves it as it is (the version, the ruff
# settings) still reuses the dependency layer below.
FROM python:3.11-slim AS requirements
COPY pyproject.toml scripts/requirements.py /src/
RUN python /src/requirements.py --pyproject /src/pyproject.toml server collect ray minari \
    > /requirements.txt

FROM python:3.11-slim
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONUNBUFFERED=1 \
    PANDR_DATA_DIR=/data
RUN useradd --create-home --uid 10001 pandr && mkdir /data && chown pandr:pandr /data
# torch from its CPU index first (the default wheel brings CUDA, gigabytes), then the rest.
COPY --from=requirements /requirements.txt /tmp/requirements.txt
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch==2.13.*" \
  && pip install -r /tmp/requirements.txt
# The source, and the package itself without its dependencies (installed above).
COPY pyproject.toml README.md /src/
COPY shared /src/shared
COPY server /src/server
COPY client /src/client
COPY migrations /src/migrations
RUN pip install --no-deps /src && rm -rf /src
USER pandr
WORKDIR /home/pandr
EXPOSE 8000
CMD ["server", "serve", "--host", "0.0.0.0", "--port", "8000"]
