"""Two tiny runs, for tests and a quick look at `make sweep` / `make report` on a CPU."""


def sweep(add):
    add("attention", "smoke")
    add("no_attention", "smoke", **{"model.variant": "no_attention"})
