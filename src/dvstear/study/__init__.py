"""The training study (the paper's user study): protocol, metrics and statistics."""
