"""WIZARD core library: every stage's logic lives here; `stages/` holds only thin CLIs.

Sub-packages by concern:
  io         typed configs (params.yaml sections), atomic writes, hashing
  backbone   the frozen pi0.5 policy (tiny offline build or a local lerobot checkpoint)
  lora       PEFT LoRA attach / save / load / merge
  sim        LIBERO offline env factory, observation conversion, rollouts
  tokenize   LoRA <-> token grids (Algorithm 1 rulebook)
  metadataset, metanet, evaluate   the meta-dataset, meta-network and evaluation harness
"""

__version__ = "0.1.0"
