# The archive service: the only component that opens the database.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
RUN pip install --no-cache-dir '.[archive]' && useradd --create-home codesharp
USER codesharp
EXPOSE 8600
# Migrations run before serving (inside `archive serve`), never at import.
CMD ["codesharp", "archive", "serve", "--host", "0.0.0.0", "--port", "8600"]
