# SEERL server: `seerl serve` on a bundle mounted at /bundle (read-only is enough).
#
#   docker build -t seerl .
#   docker run --rm -p 8000:8000 -v "$PWD/runs/pendulum/bundle:/bundle:ro" seerl
#   curl -s localhost:8000/info
#
# Settings: append flags to replace the command (`seerl serve /bundle --host 0.0.0.0 --strategy
# density`), or pass SEERL_* environment variables (`-e SEERL_TOKEN=... -e SEERL_MAX_BATCH=256`).
# Graceful shutdown drains in-flight requests for up to 30 s: use `docker stop -t 35`.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin seerl

# The CPU wheel first: a plain resolve of `torch` would pull a multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /opt/seerl
COPY pyproject.toml README.md ./
COPY seerl ./seerl
COPY server ./server
COPY trainer ./trainer
COPY clients ./clients
RUN pip install . && rm -rf /opt/seerl/build

USER seerl
WORKDIR /home/seerl
VOLUME ["/bundle"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]

# Exec form: SIGTERM reaches uvicorn directly, which drains in-flight requests before exiting.
CMD ["seerl", "serve", "/bundle", "--host", "0.0.0.0", "--port", "8000"]
