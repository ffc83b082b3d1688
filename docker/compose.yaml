# docker compose -f docker/compose.yaml up
# A cell whose devices are reached over Zenoh, through a Zenoh router:
# - zenoh:    the router; every other container connects to it (client mode);
# - foldcell: the service (HTTP API, dashboard, worker) with adapters = "zenoh";
# - devices:  `foldcell device-server`, serving the simulated cell's devices. A real cell
#             runs its own drivers instead, on the same keys (README "Devices over Zenoh");
# - postgres: the job store.
# Checked by tests/unit/test_docker_files.py (they parse, and every FOLDCELL_* variable is a
# setting foldcell accepts); not run on the development machines, which have no Docker.
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: foldcell
      POSTGRES_PASSWORD: foldcell
      POSTGRES_DB: foldcell
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "foldcell"]
      interval: 2s

  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]

  devices:
    build: {context: .., dockerfile: docker/Dockerfile}
    command: ["foldcell", "device-server"]
    depends_on: [zenoh]
    environment:
      FOLDCELL_CELL__NAME: cell-1
      FOLDCELL_CELL__ADAPTERS: sim
      FOLDCELL_ZENOH__MODE: client
      FOLDCELL_ZENOH__CONNECT: '["tcp/zenoh:7447"]'
      FOLDCELL_ZENOH__LISTEN: '[]'
      FOLDCELL_SIM__SCENE_FILE: /var/lib/foldcell/sim_scene.json
    volumes: [devices:/var/lib/foldcell]

  foldcell:
    build: {context: .., dockerfile: docker/Dockerfile}
    depends_on:
      postgres: {condition: service_healthy}
      zenoh: {condition: service_started}
    environment:
      FOLDCELL_CELL__NAME: cell-1
      FOLDCELL_CELL__ADAPTERS: zenoh
      FOLDCELL_ZENOH__MODE: client
      FOLDCELL_ZENOH__CONNECT: '["tcp/zenoh:7447"]'
      FOLDCELL_ZENOH__LISTEN: '[]'
      FOLDCELL_STORE__URL: postgresql+psycopg://foldcell:foldcell@postgres/foldcell
      FOLDCELL_ARTIFACTS__DIR: /var/lib/foldcell/artifacts
      FOLDCELL_API__TOKEN_FILE: /var/lib/foldcell/operator.token
    ports: ["8000:8000"]
    volumes: [foldcell:/var/lib/foldcell]

volumes:
  pgdata: {}
  foldcell: {}
  devices: {}
