"""Training pipeline (PyTorch lives only here): motion sources, dataset, models, losses, train, evaluate, export."""
