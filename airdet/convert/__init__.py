"""Converters from the authors' released files (detectron2 0.2 checkpoints, detectron2's MSRA ImageNet ``.pkl``)
to this package's checkpoints and backbone weights. Nothing here runs code from the files it reads."""
