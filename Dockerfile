# syntax=docker/dockerfile:1
# One image for every service of docker-compose.yml (control, recorder, api, viewer); each
# service picks its `softarm ...` command. `docker run IMAGE` alone prints the commands.

# -- the operator panel: frontend/ built to frontend/dist ---------------------------------
FROM node:20-slim AS frontend
WORKDIR /src/frontend
# The lock file alone first: the npm ci layer survives edits of the panel's sources.
COPY frontend/package.json frontend/package-lock.json ./
RUN --mount=type=cache,target=/root/.npm npm ci
COPY frontend/ ./
RUN npm run build

# -- the Python side ---------------------------------------------------------------------
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SOFTARM_DATA_DIR=/app/data
WORKDIR /app

# The dependencies listed in pyproject.toml, in a layer of their own (it survives edits of
# the code; only a change of pyproject.toml reinstalls them).
COPY pyproject.toml ./
RUN python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies'], sep='\n')" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# The project itself, from pyproject.toml. Editable, so the code stays at /app in the
# checkout's layout and paths taken relative to it (settings.panel_dir's default,
# frontend/dist; drivers/_jit.py's source hash) resolve here as in a checkout.
COPY README.md ./
COPY app/ app/
COPY drivers/ drivers/
COPY backend/ backend/
RUN pip install --no-deps -e . && softarm --help > /dev/null

COPY --from=frontend /src/frontend/dist /app/frontend/dist

# Not root. The real-time setup (SCHED_FIFO, mlockall) needs no root: the compose file's
# rtprio and memlock limits grant it. /app/data belongs to this user, so a new named
# volume mounted there does too; numba's cache goes to ~/.cache.
RUN useradd --create-home --uid 1000 softarm \
    && mkdir -p /app/data \
    && chown softarm:softarm /app/data
USER softarm
EXPOSE 8000
CMD ["softarm", "--help"]
