# meshmark scaled out: the daemon, two Celery workers, Redis (broker), PostgreSQL (registry).
#   MESHMARK_MASTER_KEY=$(openssl rand -base64 32) docker compose -f deploy/compose.yaml up -d
#   docker compose -f deploy/compose.yaml run --rm daemon meshmark init
#   docker compose -f deploy/compose.yaml run --rm daemon meshmark owners add alice
# Then drop files into the `drop` volume as inbox/<owner-id>/<path>.
x-meshmark: &meshmark
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  environment:
    MESHMARK_DB: postgresql+psycopg://meshmark:meshmark@db:5432/meshmark
    MESHMARK_MASTER_KEY: ${MESHMARK_MASTER_KEY:?set MESHMARK_MASTER_KEY (base64, 32 bytes)}
    MESHMARK_CELERY_MAX_TASKS_PER_CHILD: "50"
  volumes:
    - home:/var/lib/meshmark
    - drop:/srv/meshmark
  depends_on:
    db: {condition: service_healthy}
    redis: {condition: service_healthy}
  restart: unless-stopped

services:
  daemon:
    <<: *meshmark
    command: ["meshmark", "watch", "/srv/meshmark/inbox", "--out", "/srv/meshmark/outbox"]
    stop_grace_period: 20s

  worker:
    <<: *meshmark
    command: ["celery", "-A", "meshmark.pipeline.tasks", "worker",
              "--concurrency", "1", "-Q", "meshmark", "--without-gossip", "--without-mingle"]
    deploy:
      replicas: 2
    stop_grace_period: 60s

  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]  # queued jobs survive a broker restart
    volumes: [redis:/data]
    healthcheck: {test: ["CMD", "redis-cli", "ping"], interval: 5s, retries: 10}
    restart: unless-stopped

  db:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: meshmark
      POSTGRES_PASSWORD: meshmark
      POSTGRES_DB: meshmark
    volumes: [pg:/var/lib/postgresql/data]
    healthcheck: {test: ["CMD", "pg_isready", "-U", "meshmark"], interval: 5s, retries: 10}
    restart: unless-stopped

volumes:
  home: {}
  drop: {}
  redis: {}
  pg: {}
