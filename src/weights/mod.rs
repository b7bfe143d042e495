//! Weight files. `pth`: PyTorch zip checkpoints (restricted unpickler) and their conversion to safetensors.

pub mod pth;
