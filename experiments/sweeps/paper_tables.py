"""The paper's Tables 3 and 4: the attention model against the model without attention."""


def sweep(add):
    add("attention", "paper")
    add("no_attention", "no_attention")
