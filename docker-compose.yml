# docker compose up            — the lab on CPU, http://localhost:8000
# docker compose --profile gpu up softmpc-gpu   — the same with the GPU reserved and PyPI's torch (CUDA 13.0)
# docker compose --profile ray up ray-head ray-worker softmpc-ray   — jobs fan out on a Ray cluster (docs/ray.md)
services:
  softmpc:
    build:
      context: .
    image: softmpc:latest
    ports:
      - "8000:8000"
    environment:
      SOFTMPC_API_TOKEN: ${SOFTMPC_API_TOKEN:?set SOFTMPC_API_TOKEN (required beyond loopback)}
      SOFTMPC_DEVICE: cpu
    volumes:
      - softmpc-data:/data
    restart: unless-stopped

  softmpc-gpu:
    profiles: ["gpu"]
    build:
      context: .
      args:
        # PyPI's own torch 2.13.0 for Linux is the CUDA build (CUDA 13.0 libraries as nvidia-* wheels)
        LOCK: requirements/lock-cuda.txt
        TORCH_INDEX: https://pypi.org/simple
    image: softmpc:cuda
    ports:
      - "8000:8000"
    environment:
      SOFTMPC_API_TOKEN: ${SOFTMPC_API_TOKEN:?set SOFTMPC_API_TOKEN (required beyond loopback)}
      SOFTMPC_DEVICE: cuda
    volumes:
      - softmpc-data:/data
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    restart: unless-stopped

  # Cluster mode: a Ray head and a worker (same image, so the same code); the service joins the cluster as a
  # node without CPUs of its own and stays the only writer of the database. Tune checkpoints need storage that
  # every node sees: the data volume is mounted on all three (workers write only under artifacts/jobs/*/tune).
  ray-head:
    profiles: ["ray"]
    build:
      context: .
      args:
        LOCK: requirements/lock-ray.txt
    image: softmpc:ray
    command: ["ray", "start", "--head", "--port=6379", "--num-cpus=2", "--include-dashboard=false", "--block"]
    volumes:
      - softmpc-data:/data
    shm_size: 2gb
    restart: unless-stopped

  ray-worker:
    profiles: ["ray"]
    image: softmpc:ray
    depends_on: [ray-head]
    command: ["ray", "start", "--address=ray-head:6379", "--num-cpus=2", "--block"]
    volumes:
      - softmpc-data:/data
    shm_size: 2gb
    restart: unless-stopped

  softmpc-ray:
    profiles: ["ray"]
    image: softmpc:ray
    depends_on: [ray-head]
    ports:
      - "8000:8000"
    command: ["sh", "-c", "ray start --address=ray-head:6379 --num-cpus=0 && exec softmpc serve"]
    environment:
      SOFTMPC_API_TOKEN: ${SOFTMPC_API_TOKEN:?set SOFTMPC_API_TOKEN (required beyond loopback)}
      SOFTMPC_DEVICE: cpu
      SOFTMPC_EXECUTOR: ray
      SOFTMPC_RAY_ADDRESS: auto
    volumes:
      - softmpc-data:/data
    shm_size: 2gb
    restart: unless-stopped

volumes:
  softmpc-data:
