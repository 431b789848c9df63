"""Path-integral maximum-entropy IRL: replay buffers, numerics, training, evaluation."""
