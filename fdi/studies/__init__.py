"""Studies built on the math and the FMI side: what a user runs to judge a diagnoser.

* :mod:`fdi.studies.cosim`: the robot's scenarios by co-simulation of its FMUs;
* :mod:`fdi.studies.demo`: the main job (the paper's scenarios, co-simulated, with a report);
* :mod:`fdi.studies.plantswap`: plant-swap validation; :mod:`fdi.studies.mismatch`: the mismatch study;
* :mod:`fdi.studies.campaign`, :mod:`fdi.studies.campaign_stats`: campaigns and their statistics;
* :mod:`fdi.studies.report`, :mod:`fdi.studies.plotting`: the files and plots every run writes.
"""
