"""The shipped model weights (safetensors); a package so the files install with the wheel."""
