"""The train stage's model: Set-Transformer blocks, ST-BeamsNet, its Lightning training and its export."""
