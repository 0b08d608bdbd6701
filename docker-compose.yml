# docker compose up            — the lab on CPU, http://localhost:8000
# docker compose --profile gpu up softmpc-gpu   — the same with the GPU reserved (build arg for CUDA torch)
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
        TORCH_INDEX: https://download.pytorch.org/whl/cu124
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

volumes:
  softmpc-data:
