# forgetrace's one image: the API, the per-site ingest process and the Celery workers all run
# it, with different commands (docker-compose.yml).

# -- the web app, built where node is, so the runtime image carries no node -------------------
FROM node:22-slim AS web
WORKDIR /src/frontend
# The lock file alone first: the dependency layer is reused while only sources change.
COPY frontend/package.json frontend/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY frontend/ ./
RUN npm run build

# -- the Python runtime ---------------------------------------------------------------------
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY pyproject.toml requirements.lock README.md ./
COPY backend/ backend/
COPY workers/ workers/
COPY sim/ sim/
COPY training/ training/
COPY migrations/ migrations/
RUN pip install -c requirements.lock . && rm -rf build
# The shipped models are found relative to the working directory (FORGETRACE_POSE_MODEL and
# FORGETRACE_ACTIVITY_MODEL default to models/...), and the installed package has no web app
# beside it: FORGETRACE_WEB_APP names the copy built above.
COPY models/ models/
COPY --from=web /src/frontend/dist/ frontend/dist/
ENV FORGETRACE_WEB_APP=/app/frontend/dist \
    FORGETRACE_ENVIRONMENT=production

# Never root: the processes need only their data folder (spool, health file).
RUN useradd --system --uid 10001 --home-dir /var/lib/forgetrace --create-home forgetrace
USER forgetrace
EXPOSE 8000
# Bound to every interface inside the container; docker-compose.yml publishes it on loopback
# only, for the TLS proxy in front.
CMD ["forgetrace", "serve", "--host", "0.0.0.0", "--port", "8000"]
