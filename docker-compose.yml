# codesharp deployment topology. Start with:
#   CODESHARP_ARCHIVE_TOKEN=$(openssl rand -hex 16) docker compose up
# The archive service is the single source of truth; every other service talks to it
# over HTTP with the token. PostgreSQL is its store.
services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: codesharp
      POSTGRES_PASSWORD: ${CODESHARP_DB_PASSWORD:-codesharp}
      POSTGRES_DB: codesharp
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U codesharp -d codesharp"]
      interval: 5s
      timeout: 5s
      retries: 20

  archive:
    build:
      context: .
      dockerfile: deploy/archive.Dockerfile
    environment:
      CODESHARP_ARCHIVE_DB: postgresql+psycopg://codesharp:${CODESHARP_DB_PASSWORD:-codesharp}@postgres:5432/codesharp
      CODESHARP_ARCHIVE_TOKEN: ${CODESHARP_ARCHIVE_TOKEN:?set CODESHARP_ARCHIVE_TOKEN to a secret; writes need it}
      CODESHARP_ARCHIVE_TRUSTED_HOSTS: archive,127.0.0.1,localhost  # the Host names clients use
    ports:
      - "127.0.0.1:8600:8600"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8600/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 12

volumes:
  pgdata:
