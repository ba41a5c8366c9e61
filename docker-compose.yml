# RehabLoop with simulated devices and its SQLite database on a named volume.
# Written and kept correct by review; no Docker engine runs on the development machines (see README).
services:
  rehabloop:
    build: .
    image: rehabloop:0.1.0
    environment:
      REHABLOOP_VAR_DIR: /data
      REHABLOOP_HOST: 0.0.0.0          # inside the container; published on the host's loopback only below
      REHABLOOP_PORT: "8000"
      REHABLOOP_STATIONS: '{"bench": "sim", "ndt": "sim", "lokomat": "sim", "lokomat_vo2": "sim"}'
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - rehabloop-data:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health')"]
      interval: 30s
      timeout: 5s
      retries: 3
    restart: unless-stopped

volumes:
  rehabloop-data:
