"""Learning rate x batch size around the paper's Adam 1e-4, batch 64."""


def sweep(add):
    for lr in (3e-5, 1e-4, 3e-4):
        for batch in (32, 64, 128):
            add(f"lr{lr:g}_b{batch}", "paper", learning_rate=lr, batch_size=batch)
