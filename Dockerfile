# One image for every service of docker-compose.yml: the SITL vehicles, the companions, the
# coordinator. The console scripts `sitl`, `companion` and `mission-io` are on PATH.
FROM python:3.11-slim

# the scientific wheels (numpy, scipy, rasterio, pyproj, shapely, laspy, casadi, osqp) are
# manylinux wheels with their libraries inside: no system packages are needed
WORKDIR /app
COPY pyproject.toml README.md ./
COPY mission_io ./mission_io
COPY companion ./companion
COPY sitl ./sitl
RUN pip install --no-cache-dir . && rm -rf /root/.cache

# the built-in vineyard's parcel, for `mission-io survey` in the survey service
COPY tests/fixtures/parcels/parcel_f.geojson /app/data/parcel_f.geojson

# every service writes into the shared /demo-out volume
RUN useradd --create-home --uid 1000 demo && mkdir /demo-out && chown demo /demo-out
USER demo
WORKDIR /demo-out
# `docker run vineyard-companion` plays the whole demo into /demo-out (README, first command)
CMD ["companion", "demo", "--out", "/demo-out"]
