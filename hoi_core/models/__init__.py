"""Models, one per file: resnet.py, pvqvae.py, svho.py; configs.py holds their presets."""
