# Slim batch image: the entrypoint is the `teachers` CLI.
#   docker build -t teachers .
#   docker run --rm -v "$PWD/runs:/data/runs" teachers data simulate --seed 0 --out runs/sim
#   docker run --rm -w /opt/teachers -v "$PWD/runs:/data/runs" teachers \
#       pipeline run pipelines/demo.yaml --workdir /data/runs/demo
# The Debian release is pinned: plain python:3.11-slim moved from bookworm to trixie in August
# 2025, and docker/rootfs_check.sh proves this recipe on bookworm (docker/rootfs_check.log).
FROM python:3.11-slim-bookworm

ENV PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    TEACHERS_NO_PROGRESS=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache

# The eclipse-sumo wheel's binaries link libX11, libXext, libXrender, libGL and libatomic, which
# the slim image lacks (`teachers data simulate` would fail at its first stage without them;
# without libatomic1 every SUMO binary fails to load). Debian's versions, unpinned, so a
# rebuild picks up security fixes.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libx11-6 libxext6 libxrender1 libgl1 libatomic1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/teachers
COPY pyproject.toml README.md ./
COPY teachers ./teachers
COPY pipelines ./pipelines

# torch is pinned exactly; the CPU wheel index keeps the image free of CUDA libraries. The
# cluster extra (dask.distributed, ray) is what pipelines/batch/dask-cluster.md's workers run;
# its versions are bounded in pyproject.toml. The kernels are compiled from the installed
# package: numba keys its cache by the source directory, and a plain `python -m` here would
# import ./teachers (the COPY), leaving every container to recompile (-P: no cwd on sys.path).
# hadolint ignore=DL3013
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install '.[cluster]' \
    && python -P -m teachers.cluster.kernels

RUN useradd --create-home --uid 1000 teachers \
    && mkdir -p /data && chown 1000:1000 /data \
    && chown -R 1000:1000 /opt/numba-cache
USER 1000
WORKDIR /data
ENTRYPOINT ["teachers"]
CMD ["--help"]
