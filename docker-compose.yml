# KnOTS Studio for a lab: PostgreSQL for the rows, Redis for the job queue, one web server and job
# workers, all sharing one data directory (the image store) through the `knots-data` volume.
#   docker compose up -d --build               # start; the first admin's password is in `docker compose logs web`
#   docker compose up -d --scale worker=4      # more job workers on this machine
# Workers on other machines: docs/deploy.md. Change the password below (and in the two URLs) first.
name: knots

x-knots-env: &knots-env
  KNOTS_DATABASE_URL: postgresql+psycopg://knots:change-me@postgres:5432/knots
  KNOTS_QUEUE_URL: redis://redis:6379/0
  KNOTS_DATA_DIR: /data

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: knots
      POSTGRES_PASSWORD: change-me
      POSTGRES_DB: knots
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U knots -d knots"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  redis:
    image: redis:7
    # Append-only file: queued chunks survive a Redis restart (they would be queued again anyway).
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  web:
    build: .
    image: knots-studio:latest
    command: ["knots", "serve", "--host", "0.0.0.0", "--port", "8000", "--web-workers", "2"]
    environment: *knots-env
    ports:
      - "8000:8000"
    volumes:
      - knots-data:/data
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    restart: unless-stopped

  worker:
    image: knots-studio:latest
    command: ["knots", "worker"]
    environment: *knots-env
    volumes:
      - knots-data:/data
    depends_on:
      web:
        condition: service_started
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    # SIGTERM lets the running chunk commit; give it time before SIGKILL.
    stop_grace_period: 60s
    restart: unless-stopped

volumes:
  pgdata:
  redisdata:
  knots-data:
