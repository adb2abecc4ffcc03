# The archive service: the only component that opens the database. Slim: no JAX, no torch.
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
RUN pip wheel --no-cache-dir --no-deps --wheel-dir /wheels .

FROM python:3.11-slim
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir "$(ls /wheels/codesharp-*.whl)[archive]" && rm -rf /wheels \
    && useradd --create-home --uid 10001 codesharp
USER codesharp
EXPOSE 8600
# Migrations run before serving (inside `archive serve`), never at import.
CMD ["codesharp", "archive", "serve", "--host", "0.0.0.0", "--port", "8600"]
