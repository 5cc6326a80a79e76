"""File handling below the paper's parts: the restricted unpickler (`safe_pickle`), torch `.pth` files read
without torch (`torch_checkpoint`), atomic writes (`atomic_files`) and mesh export (`mesh_export`)."""
