"""Stage I: the spatio-temporal Transformer that infers who is cooperative."""
