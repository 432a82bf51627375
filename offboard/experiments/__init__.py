"""The paper's experiments, reproduced: Table 1 (identification) and Table 2 (learning)."""
