# The runtime of the Ray head, the Ray workers and the run's driver: the `run` extra (Ray,
# JAX, the learner, CPU torch for the text embedder) and TensorBoard. Two targets:
#   cpu (the default)   docker build -f deploy/runtime.Dockerfile --target cpu .
#   gpu                 docker build -f deploy/runtime.Dockerfile --target gpu .   (jax[cuda12])
# Every image runs Python 3.11 and the Ray version pyproject.toml pins, as the archive does.
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
RUN pip wheel --no-cache-dir --no-deps --wheel-dir /wheels .

FROM python:3.11-slim AS cpu
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir --extra-index-url "$TORCH_INDEX" "$(ls /wheels/codesharp-*.whl)[run]" "tensorboard>=2.16" \
    && rm -rf /wheels && useradd --create-home --uid 10001 codesharp \
    && mkdir -p /runs /home/codesharp/.cache && chown codesharp /runs /home/codesharp/.cache
# Named volumes mounted on these start with their owner (the non-root user); the workers' root is read-only.
USER codesharp
WORKDIR /home/codesharp
ENV CODESHARP_LOG_FORMAT=json
CMD ["codesharp", "run", "--help"]

FROM cpu AS gpu
USER root
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir --extra-index-url https://download.pytorch.org/whl/cpu "$(ls /wheels/codesharp-*.whl)[gpu]" \
    && rm -rf /wheels
USER codesharp
