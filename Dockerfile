# RehabLoop service with simulated devices.  Not built on the development machines (no Docker engine there);
# kept in step with the Makefile: same pinned constraints, same uPlot vendoring, same `rehabloop serve`.
FROM python:3.11-slim-bookworm

ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONUNBUFFERED=1 \
    REHABLOOP_HOST=0.0.0.0 REHABLOOP_VAR_DIR=/data REHABLOOP_VISER_HOST=127.0.0.1

# pango: WeasyPrint's PDF report
RUN apt-get update && apt-get install -y --no-install-recommends nodejs npm gcc g++ gfortran \
    libpango-1.0-0 libpangoft2-1.0-0 libharfbuzz-subset0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY backend backend
COPY sim_devices sim_devices
COPY migrations migrations
COPY alembic.ini package.json package-lock.json ./
COPY frontend_static frontend_static
RUN pip install --no-cache-dir -c constraints.txt . \
    && npm ci --omit=dev --no-audit --no-fund \
    && mkdir -p frontend_static/vendor/uplot \
    && cp node_modules/uplot/dist/uPlot.iife.min.js node_modules/uplot/dist/uPlot.min.css frontend_static/vendor/uplot/ \
    && rm -rf node_modules

VOLUME ["/data"]
EXPOSE 8000
# Inside the container the service listens on the container's interface so the port mapping can reach it;
# docker-compose.yml publishes it on the host's loopback only.
CMD ["rehabloop", "serve"]
