"""Training: episodic 2-way contrastive training on base classes (live episodes or the feature cache), on one
machine or across GPUs and nodes with torchrun, resumable; fine-tuning; turning a run into a release file."""
