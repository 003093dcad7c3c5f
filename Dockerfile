# One image for both services: the server and the client share the `pandr` distribution.
FROM python:3.11-slim
ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1
WORKDIR /app
COPY pyproject.toml README.md alembic.ini* ./
COPY shared ./shared
COPY server ./server
COPY client ./client
COPY migrations ./migrations
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch==2.13.*" \
  && pip install ".[server,collect,ray]"
EXPOSE 8000
CMD ["server", "serve", "--host", "0.0.0.0", "--port", "8000"]
