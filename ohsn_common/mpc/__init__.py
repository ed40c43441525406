"""Stage III: the cooperation-aware MPC with discrete-time CBFs, solved with PIQP."""
