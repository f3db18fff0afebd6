"""Evaluation with the paper's protocol: N-way K-shot over support groups, COCO metrics by pycocotools, mean and
std over the groups, and the report."""
