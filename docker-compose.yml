# codesharp deployment: the whole loop. Copy .env.example to .env, set its secrets, then
#   docker compose up                      # PostgreSQL, the archive, a Ray head and worker, the run, TensorBoard
#   docker compose up --scale ray-worker=3 # more CPU workers
#   docker compose --profile gpu up        # + a GPU worker (NVIDIA; the gpu image with jax[cuda12])
#   docker compose --profile vllm up       # + a vLLM server on a GPU; set CODESHARP_FM=openai (see .env.example)
#   docker compose --profile ollama up     # + an Ollama server on CPU;  set CODESHARP_FM=openai
# Open on the host (loopback only): the archive and its page http://127.0.0.1:8600/ui/,
# the Ray dashboard http://127.0.0.1:8265, TensorBoard http://127.0.0.1:6006.
# The archive is the single source of truth; every other service talks to it over HTTP
# with the token. No default secrets: compose refuses to start without them.
x-runtime: &runtime
  image: codesharp-runtime:0.1.0
  build:
    context: .
    dockerfile: deploy/runtime.Dockerfile
    target: cpu
  restart: unless-stopped
  shm_size: 2gb  # Ray's object store
  environment: &runtime-env
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN: ${CODESHARP_RAY_TOKEN:?set CODESHARP_RAY_TOKEN to a secret (openssl rand -hex 32); Ray nodes and the run share it}
    CODESHARP_LOG_FORMAT: json

# The Ray workers run the sandbox checks of FM-written code. Each check is a child process
# that enters a user, network and mount namespace of its own, covers the run's files with
# read-only tmpfs mounts, drops every capability and runs under CPU, memory, file and
# process limits (services/sandbox). The container around it adds: a non-root user (the
# image's), no capabilities, no new privileges, a read-only root file system (writable:
# /tmp, the compile cache volume), a memory cap, and a seccomp profile that refuses what the
# container never needs but, unlike Docker's default, lets the check enter its namespaces
# (deploy/seccomp/sandbox.json; why and what it allows: deploy/seccomp/generate.py). Docker's
# default AppArmor profile forbids every mount, the check's tmpfs covers included, hence
# apparmor=unconfined; hosts that restrict unprivileged user namespaces (Ubuntu 23.10+,
# kernel.apparmor_restrict_unprivileged_userns=1) need that sysctl at 0 or an AppArmor
# profile with `userns,`. Without these the sandbox refuses to check code, saying why.
x-sandboxed: &sandboxed
  read_only: true
  tmpfs:
    - /tmp:size=8g,mode=1777  # Ray's session directory and the checks' temporary directories
  cap_drop: [ALL]
  security_opt:
    - no-new-privileges:true
    - seccomp=./deploy/seccomp/sandbox.json
    - apparmor=unconfined
  mem_limit: ${CODESHARP_WORKER_MEMORY:-16g}
  volumes:
    - fm-cache:/home/codesharp/.cache  # the JAX compile cache (the root is read-only)

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: codesharp
      POSTGRES_PASSWORD: ${CODESHARP_DB_PASSWORD:?set CODESHARP_DB_PASSWORD to a secret for the archive's database}
      POSTGRES_DB: codesharp
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U codesharp -d codesharp"]
      interval: 5s
      timeout: 5s
      retries: 20

  archive:
    image: codesharp-archive:0.1.0
    build:
      context: .
      dockerfile: deploy/archive.Dockerfile
    restart: unless-stopped
    command: ["codesharp", "archive", "serve", "--host", "0.0.0.0", "--port", "8600"]  # migrations, then serving
    environment:
      CODESHARP_ARCHIVE_DB: postgresql+psycopg://codesharp:${CODESHARP_DB_PASSWORD}@postgres:5432/codesharp
      CODESHARP_ARCHIVE_TOKEN: ${CODESHARP_ARCHIVE_TOKEN:?set CODESHARP_ARCHIVE_TOKEN to a secret; writes need it}
      CODESHARP_ARCHIVE_TRUSTED_HOSTS: archive,127.0.0.1,localhost  # the Host names clients use
      CODESHARP_LOG_FORMAT: json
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

  ray-head:
    <<: *runtime
    # No actor is scheduled on the head; its GCS port (6379) stays inside the compose network.
    # Ray Jobs' drivers run here (`ray job submit`, see the README): the runs volume and the
    # archive's token are theirs.
    command: ["ray", "start", "--head", "--block", "--port=6379", "--num-cpus=0", "--dashboard-host=0.0.0.0",
              "--dashboard-port=8265", "--disable-usage-stats"]
    environment:
      <<: *runtime-env
      CODESHARP_ARCHIVE_TOKEN: ${CODESHARP_ARCHIVE_TOKEN:?set CODESHARP_ARCHIVE_TOKEN to a secret; writes need it}
    volumes:
      - runs:/runs
      - fm-cache:/home/codesharp/.cache
    ports:
      - "127.0.0.1:8265:8265"  # the dashboard and the job API, on the host's loopback only
    healthcheck:
      test: ["CMD", "ray", "health-check", "--address", "127.0.0.1:6379"]
      interval: 10s
      timeout: 10s
      retries: 12

  ray-worker:
    <<: [*runtime, *sandboxed]
    # CPU workers: the learner, the evaluators, the sandbox workers and the FM actors land here.
    command: ["ray", "start", "--address=ray-head:6379", "--block", "--disable-usage-stats"]
    depends_on:
      ray-head:
        condition: service_healthy
    healthcheck: &worker-health
      test: ["CMD", "ray", "health-check", "--address", "ray-head:6379"]
      interval: 15s
      timeout: 10s
      retries: 8

  run:
    <<: *runtime
    # The driver. A restarted container resumes its run (same run directory on the runs volume).
    restart: on-failure
    command: ["codesharp", "run", "--json", "--resume-if-exists", "--run-dir", "/runs/${CODESHARP_RUN_NAME:-compose}",
              "--archive-url", "http://archive:8600", "--ray-address", "ray-head:6379", "--preset", "${CODESHARP_PRESET:-demo}"]
    environment:
      <<: *runtime-env
      CODESHARP_ARCHIVE_TOKEN: ${CODESHARP_ARCHIVE_TOKEN:?set CODESHARP_ARCHIVE_TOKEN to a secret; writes need it}
      CODESHARP_RUN_NAME: ${CODESHARP_RUN_NAME:-compose}
      CODESHARP_CONFIG: ${CODESHARP_CONFIG:-}  # a TOML file on the runs volume, e.g. /runs/my.toml
      CODESHARP_FM: ${CODESHARP_FM:-offline}
      CODESHARP_FM_BASE_URL: ${CODESHARP_FM_BASE_URL:-}
      CODESHARP_FM_MODEL: ${CODESHARP_FM_MODEL:-}
    volumes:
      - runs:/runs
      - fm-cache:/home/codesharp/.cache
    healthcheck:  # the run has started (its settings are written once the archive and Ray answered)
      test: ["CMD-SHELL", "test -f /runs/$${CODESHARP_RUN_NAME:-compose}/run.json"]
      interval: 15s
      timeout: 5s
      retries: 40
    depends_on:
      archive:
        condition: service_healthy
      ray-head:
        condition: service_healthy

  tensorboard:
    <<: *runtime
    command: ["tensorboard", "--logdir", "/runs", "--host", "0.0.0.0", "--port", "6006"]
    ports:
      - "127.0.0.1:6006:6006"
    volumes:
      - runs:/runs:ro
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:6006/', timeout=3)"]
      interval: 15s
      timeout: 5s
      retries: 8

  ray-worker-gpu:
    <<: [*runtime, *sandboxed]
    profiles: [gpu, vllm]
    image: codesharp-runtime-gpu:0.1.0
    build:
      context: .
      dockerfile: deploy/runtime.Dockerfile
      target: gpu
    command: ["ray", "start", "--address=ray-head:6379", "--block", "--disable-usage-stats"]
    depends_on:
      ray-head:
        condition: service_healthy
    healthcheck: *worker-health
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  vllm:
    profiles: [vllm]
    image: vllm/vllm-openai:v0.11.0
    restart: unless-stopped
    command: ["--model", "${CODESHARP_VLLM_MODEL:-Qwen/Qwen2.5-7B-Instruct}", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      HF_TOKEN: ${HF_TOKEN:-}
    volumes:
      - fm-models:/root/.cache/huggingface
    ipc: host
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=3)"]
      interval: 15s
      timeout: 5s
      retries: 60
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  ollama:
    profiles: [ollama]
    image: ollama/ollama:0.12.6
    restart: unless-stopped
    volumes:
      - fm-models:/root/.ollama
    healthcheck:
      test: ["CMD", "ollama", "list"]
      interval: 15s
      timeout: 5s
      retries: 20

volumes:
  pgdata:
  runs:
  fm-cache:
  fm-models:
