# forgetrace in production: PostgreSQL, Redis, the API, one ingest process per site and Celery
# workers (README.md, "Production"). Secrets come from the environment or `.env` beside this
# file, never from this file: `${VAR:?...}` refuses to start without them. The ingest token
# is a file (secrets/ingest_token), because it can only be created once the API's database
# exists. Every port is published on loopback only: TLS termination in front of the API
# (a reverse proxy on the host) is what the plant's network sees.

x-forgetrace: &forgetrace
  build: .
  image: forgetrace:${FORGETRACE_VERSION:-latest}
  restart: unless-stopped
  environment: &forgetrace-env
    FORGETRACE_ENVIRONMENT: production
    # URL-safe passwords only (openssl rand -hex 24): they are pasted into these URLs.
    FORGETRACE_DATABASE_URL: postgresql+psycopg://forgetrace:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/forgetrace
    FORGETRACE_BROKER_URL: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD}@redis:6379/0
    FORGETRACE_SITE: /etc/forgetrace/site.yaml
    FORGETRACE_BACKEND_URL: http://api:8000
  volumes:
    # The site file names the cameras' RTSP URLs with their credentials: read-only, and kept
    # out of the image.
    - ${FORGETRACE_SITE_FILE:?set FORGETRACE_SITE_FILE to the site file}:/etc/forgetrace/site.yaml:ro

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_DB: forgetrace
      POSTGRES_USER: forgetrace
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U forgetrace -d forgetrace"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 30s

  redis:
    image: redis:7
    restart: unless-stopped
    # noeviction: a full Redis must refuse new tasks, not silently drop queued ones
    # (NOTES.md, "Celery and Redis"); appendonly keeps the queue across a restart.
    command:
      - redis-server
      - --requirepass
      - ${REDIS_PASSWORD:?set REDIS_PASSWORD}
      - --maxmemory-policy
      - noeviction
      - --appendonly
      - "yes"
    environment:
      # redis-cli reads the password from here, so it is not on the healthcheck's command line.
      REDISCLI_AUTH: ${REDIS_PASSWORD:?set REDIS_PASSWORD}
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "redis-cli ping | grep -q PONG"]
      interval: 10s
      timeout: 5s
      retries: 5

  api:
    <<: *forgetrace
    # Migrations first: `serve` refuses a database at another schema revision.
    command: ["sh", "-c", "forgetrace db upgrade && exec forgetrace serve --host 0.0.0.0 --port 8000 --log-format json"]
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      <<: *forgetrace-env
      # uvicorn believes X-Forwarded-Proto only from these addresses; the TLS proxy on the host
      # reaches the container from Docker's bridge, not from 127.0.0.1. Trusting any address is
      # safe only because the port is published on loopback alone: nothing else can connect.
      # Without it the session cookie would never be marked Secure.
      FORWARDED_ALLOW_IPS: ${FORWARDED_ALLOW_IPS:-*}
    ports:
      - "127.0.0.1:${FORGETRACE_API_PORT:-8000}:8000"
    healthcheck:
      # Readiness, not liveness: the schema is current and the projection has caught up.
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/ready', timeout=4)"]
      interval: 15s
      timeout: 5s
      retries: 4
      # Folding a long log at start takes a while; failures then do not count.
      start_period: 120s

  ingest:
    <<: *forgetrace
    command:
      - forgetrace
      - ingest
      - --site
      - /etc/forgetrace/site.yaml
      - --token-file
      - /run/secrets/ingest_token
      - --spool
      - /var/lib/forgetrace/spool
      - --health-file
      - /var/lib/forgetrace/ingest-health.json
    secrets:
      - ingest_token
    volumes:
      - ${FORGETRACE_SITE_FILE:?set FORGETRACE_SITE_FILE to the site file}:/etc/forgetrace/site.yaml:ro
      # The spool keeps facts the API could not take yet: it must survive a restart.
      - ingest-spool:/var/lib/forgetrace
    depends_on:
      api:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      # The health file is written once the cameras are opened, and on every change.
      test: ["CMD-SHELL", "test -s /var/lib/forgetrace/ingest-health.json"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 60s

  worker:
    <<: *forgetrace
    command: ["forgetrace", "worker"]
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      # The worker is PID 1 (its death ends the container); this checks it can reach its broker.
      test: ["CMD", "python", "-c", "import os, redis; redis.Redis.from_url(os.environ['FORGETRACE_BROKER_URL']).ping()"]
      interval: 30s
      timeout: 5s
      retries: 3

secrets:
  ingest_token:
    # `forgetrace users token create --name site-1-perception --scope ingest` prints it.
    file: ${FORGETRACE_SECRETS_DIR:-./secrets}/ingest_token

volumes:
  postgres-data:
  redis-data:
  ingest-spool:
