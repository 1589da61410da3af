# SEERL server: `seerl serve` on a bundle mounted at /bundle (read-only is enough), or on the
# embedded default bundle shipped with the package when nothing is mounted.
#
#   docker build -t seerl .
#   docker run --rm -p 8000:8000 seerl                      # the embedded default bundle
#   docker run --rm -p 8000:8000 -v "$PWD/runs/pendulum/bundle:/bundle:ro" seerl
#   curl -s localhost:8000/info
#
# Settings: append flags (`docker run ... seerl --strategy density`), or pass SEERL_* environment
# variables (`-e SEERL_TOKEN=... -e SEERL_MAX_BATCH=256`); a first argument that is not a flag runs
# as a command (`docker run ... seerl seerl evaluate ...`). docker/entrypoint.sh says how.
# Graceful shutdown drains in-flight requests for up to 30 s: use `docker stop -t 35`.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SEERL_HOST=0.0.0.0 \
    SEERL_PORT=8000

RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin seerl

# The CPU wheel first: a plain resolve of `torch` would pull a multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /opt/seerl
COPY pyproject.toml README.md ./
COPY seerl ./seerl
COPY server ./server
COPY trainer ./trainer
COPY clients ./clients
# the 'onnx' extra: the server's forward runs in ONNX Runtime (--backend auto, faster on CPU)
RUN pip install ".[onnx]" && rm -rf /opt/seerl/build
COPY docker/entrypoint.sh /usr/local/bin/seerl-entrypoint
RUN chmod 0755 /usr/local/bin/seerl-entrypoint

USER seerl
WORKDIR /home/seerl
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('SEERL_PORT', '8000'), timeout=4).status == 200 else 1)"]

# /bundle is a mount point, not a VOLUME: an image run without -v gets no empty anonymous volume
# there, and the entrypoint serves the embedded bundle. Exec form and `exec` in the script:
# SIGTERM reaches uvicorn directly, which drains in-flight requests before exiting.
ENTRYPOINT ["/usr/local/bin/seerl-entrypoint"]
CMD []
