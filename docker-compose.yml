# apfnav: router + sim + navigator + apf + lyapunov + Rerun bridge, one image.
#   docker compose up            (or: podman-compose up)
# The services find the router by name (APFNAV_ROUTER) and run as Zenoh
# clients, so every sample goes through the router: containers cannot reach
# each other's loopback listeners. Multicast scouting stays off.
x-apfnav: &apfnav
  image: apfnav:latest
  build:
    context: .
    args:
      BASE_IMAGE: ${APFNAV_BASE_IMAGE:-python:3.11-slim-bookworm}
  environment:
    APFNAV_ROUTER: tcp/router:7447
    APFNAV_NS: robot
    APFNAV_LOG: INFO
  restart: "no"
  stop_grace_period: 10s

services:
  router:
    <<: *apfnav
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "127.0.0.1:7447:7447"
    healthcheck:
      test: ["CMD", "apfnav", "health", "router", "--connect", "tcp/127.0.0.1:7447"]
      interval: 5s
      timeout: 10s
      retries: 10

  apf:
    <<: *apfnav
    command: ["apf", "${APFNAV_SCENARIO:-paper_obstacle}", "--mode", "client"]
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "apfnav", "health", "apf"]
      interval: 5s
      timeout: 10s
      retries: 10

  lyapunov:
    <<: *apfnav
    command: ["lyapunov", "${APFNAV_SCENARIO:-paper_obstacle}", "--mode", "client"]
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "apfnav", "health", "lyapunov"]
      interval: 5s
      timeout: 10s
      retries: 10

  navigator:
    <<: *apfnav
    command: ["navigator", "${APFNAV_SCENARIO:-paper_obstacle}", "--mode", "client"]
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "apfnav", "health", "navigator"]
      interval: 5s
      timeout: 10s
      retries: 10

  bridge:
    <<: *apfnav
    command: ["bridge", "${APFNAV_SCENARIO:-paper_obstacle}", "--mode", "client",
              "--save", "/recordings/run.rrd"]
    volumes:
      - recordings:/recordings
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "apfnav", "health", "rerun_bridge"]
      interval: 5s
      timeout: 10s
      retries: 10

  sim:
    <<: *apfnav
    command: ["sim", "${APFNAV_SCENARIO:-paper_obstacle}", "--speed", "${APFNAV_SPEED:-1}", "--mode", "client",
              "--summary", "/recordings/summary.json"]
    volumes:
      - recordings:/recordings
    depends_on:
      apf:
        condition: service_healthy
      lyapunov:
        condition: service_healthy
      navigator:
        condition: service_healthy
      bridge:
        condition: service_healthy

  # ROS 2 over rmw_zenoh (off by default: docker compose --profile ros2 up). APFNAV_ROS2_ROLE=mirror shows
  # the sim to ROS 2 tools; robot (with APFNAV_ROUTER pointing at the robot's router) drives a TurtleBot3.
  ros2:
    <<: *apfnav
    profiles: ["ros2"]
    command: ["ros2", "--role", "${APFNAV_ROS2_ROLE:-mirror}", "--mode", "client"]
    environment:
      APFNAV_ROUTER: tcp/router:7447
      APFNAV_NS: robot
      APFNAV_LOG: INFO
      ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "apfnav", "health", "ros2_bridge"]
      interval: 5s
      timeout: 10s
      retries: 10

  # An MCAP bag of the bus (off by default: docker compose --profile bag up). It joins when it is up, so
  # it may miss the first steps; `apfnav run --bag` records from step 0.
  recorder:
    <<: *apfnav
    profiles: ["bag"]
    command: ["record", "/recordings/run.mcap", "${APFNAV_SCENARIO:-paper_obstacle}", "--mode", "client"]
    volumes:
      - recordings:/recordings
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "apfnav", "health", "recorder"]
      interval: 5s
      timeout: 10s
      retries: 10

volumes:
  recordings:
