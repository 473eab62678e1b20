# One image for every process of a formation: `formation plant ...` or
# `formation companion ...` (see docker/compose.yaml).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY mavlink_dialect ./mavlink_dialect
COPY companion ./companion
COPY sitl_plant ./sitl_plant
COPY formation ./formation
COPY configs ./configs
RUN pip install --no-cache-dir .
ENTRYPOINT ["formation"]
