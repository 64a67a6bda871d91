# Slim batch image: the entrypoint is the `teachers` CLI.
#   docker build -t teachers .
#   docker run --rm -v "$PWD/runs:/data/runs" teachers data simulate --seed 0 --out runs/sim
#   docker run --rm -w /opt/teachers -v "$PWD/runs:/data/runs" teachers \
#       pipeline run pipelines/demo.yaml --workdir /data/runs/demo
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    TEACHERS_NO_PROGRESS=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache

WORKDIR /opt/teachers
COPY pyproject.toml README.md ./
COPY teachers ./teachers
COPY pipelines ./pipelines

# torch is pinned exactly; the CPU wheel index keeps the image free of CUDA libraries.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install . \
    && python -m teachers.cluster.kernels

RUN useradd --create-home --uid 1000 teachers \
    && mkdir -p /data && chown 1000:1000 /data \
    && chown -R 1000:1000 /opt/numba-cache
USER 1000
WORKDIR /data
ENTRYPOINT ["teachers"]
CMD ["--help"]
