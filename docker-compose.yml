# softarm in containers: what `softarm run` supervises in one process tree, as four services
# of one image (./Dockerfile).
#
#   SOFTARM_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))') docker compose up --build
#   then open http://127.0.0.1:8000/?token=$SOFTARM_TOKEN   (the 3D view: /viewer/)
#
# How the services find each other. `control` is the pod: the others join its namespaces.
#
# - Shared memory. The control process publishes on the file /dev/shm/softarm, which every
#   reader maps. `ipc: shareable` on control and `ipc: "service:control"` on the others put
#   them in control's IPC namespace, and with it on control's /dev/shm tmpfs.
# - PIDs (`pid: "service:control"`). The readers judge the control process alive by its
#   heartbeat AND by the writer pid in the segment's header (os.kill(pid, 0) in
#   app/rt/shm.py): that pid means something only in control's PID namespace. It also ties
#   the readers' lifetime to control's: when control stops or restarts, its PID namespace
#   goes and the kernel kills the readers with it; Docker restarts them and they join the
#   new control's /dev/shm (a reader left behind would keep the old one and see nothing).
# - Network (`network_mode: "service:control"` for api and viewer). The API proxies the
#   3D view at http://127.0.0.1:{SOFTARM_VISER_PORT} (backend/main.py) and the viewer posts
#   its E-STOP to the API at 127.0.0.1 too, so both live in one network namespace. It is
#   control's, not the api's: a namespace is joined when a container starts, so a restarted
#   api would leave a viewer joined to its namespace on the old one; control outlives
#   both, and a control restart restarts them anyway (above). Hence the API's port is
#   published on control. viser listens on localhost only: it is reached through the
#   API's /viewer/ proxy, behind the token.
# - Files. The recorder writes run files and the catalog to the `data` volume; the API
#   reads them there (and appends the audit log, which the recorder reads).
#
# Settings are SOFTARM_* variables (app/settings.py). SOFTARM_TOKEN is required: the
# API and the viewer must share it (unset, each process would make up its own). Compose
# reads it from the environment or ./.env (only for ${...} here: .env is not passed on).

x-softarm: &softarm
  build:
    context: .
    dockerfile: Dockerfile
  image: softarm:latest
  init: true # tini as PID 1: forwards SIGTERM, reaps orphans of the shared PID namespace
  restart: unless-stopped
  environment: &env
    SOFTARM_SEGMENT: softarm
    SOFTARM_DATA_DIR: /app/data
    SOFTARM_PORT: "8000"
    SOFTARM_VISER_PORT: "8080"
    SOFTARM_TOKEN: ${SOFTARM_TOKEN:?set SOFTARM_TOKEN (environment or ./.env) to the API access token}

x-after-control: &after-control
  control:
    condition: service_healthy # publishing on the segment, as the supervisor waits for
    restart: true # `docker compose restart control` restarts this one too

services:
  # The 2 kHz real-time loop on the simulator. For the testbed: append
  # "--driver", "testbed", "--testbed-addr", "HOST:PORT".
  control:
    <<: *softarm
    command: ["softarm", "control", "--name", "softarm", "--driver", "sim"]
    ipc: shareable
    # The loop asks for SCHED_FIFO priority 50, one CPU and mlockall (app/rt/loop.py).
    # As the image's non-root user the rtprio and memlock limits are what allow them;
    # SYS_NICE does for a process running as root (`user: root`). On a kernel with
    # RT group scheduling (cgroup v1, CONFIG_RT_GROUP_SCHED) also give `cpu_rt_runtime`.
    # The loop takes the highest CPU; to keep the readers off it, as `softarm run` does,
    # give them `cpuset` with the other CPUs (e.g. "0-2" on a four-CPU machine).
    cap_add:
      - SYS_NICE
    ulimits:
      rtprio: 99
      memlock: -1
    ports:
      # The API server (api shares this network namespace). Local only, like the default
      # SOFTARM_HOST; write "8000:8000" to open it to the network (every route needs the token).
      - "127.0.0.1:8000:8000"
    stop_grace_period: 20s # SIGTERM ramps the joint to the safe state first
    healthcheck:
      # A fresh heartbeat from a live writer on the segment.
      test:
        - CMD
        - python
        - -c
        - "import os, sys; from app.rt import shm; seg = shm.SegmentReader(os.environ['SOFTARM_SEGMENT'], writable=False); sys.exit(0 if seg.writer_alive(1.0) else 1)"
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s # the first start compiles the loop (numba)

  # Every live run from the ring to run files (HDF5) and the catalog in the data volume.
  recorder:
    <<: *softarm
    command: ["softarm", "record", "--name", "softarm", "--data-dir", "/app/data"]
    ipc: "service:control"
    pid: "service:control"
    network_mode: none # it reads shared memory and writes files, nothing else
    volumes:
      - data:/app/data
    depends_on: *after-control

  # The operator API and panel (FastAPI); settings from SOFTARM_*.
  api:
    <<: *softarm
    command: ["softarm", "api"]
    environment:
      <<: *env
      SOFTARM_HOST: "0.0.0.0" # inside the container, so that the published port reaches it
    ipc: "service:control"
    pid: "service:control"
    network_mode: "service:control"
    volumes:
      - data:/app/data
    depends_on: *after-control
    healthcheck:
      # /api/health answers with the token only.
      test:
        - CMD
        - python
        - -c
        - "import os, urllib.request as u; u.urlopen(u.Request('http://127.0.0.1:' + os.environ['SOFTARM_PORT'] + '/api/health', headers={'Authorization': 'Bearer ' + os.environ['SOFTARM_TOKEN']}), timeout=3)"
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 20s

  # The 3D view (viser) on localhost:8080 of the shared network namespace, proxied by the
  # API at /viewer/. Its E-STOP goes through the API (audited); the token is SOFTARM_TOKEN.
  viewer:
    <<: *softarm
    command:
      - softarm
      - viewer
      - --segment
      - softarm
      - --host
      - 127.0.0.1
      - --port
      - "8080"
      - --api-url
      - http://127.0.0.1:8000
    ipc: "service:control"
    pid: "service:control"
    network_mode: "service:control"
    depends_on: *after-control
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request as u; u.urlopen('http://127.0.0.1:8080/', timeout=3)"
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 30s

volumes:
  data:
