"""ssd6d.eval: metrics of the SSD-6D paper and the BOP'19 protocol, tables and plots.

- detection: greedy IoU matching, precision/recall, F1 sweep over the score threshold, AP
- pose: ADD, ADD-S, rotation/translation error, pose IoU and VSS from rendered masks
- bop_errors: VSD, MSSD, MSPD and the symmetry transformations they minimise over
- bop: the BOP'19 protocol: matching per target, average recalls, ``evaluate_bop``
- tables / plots: per-object Markdown/CSV tables and PNG plots
"""
