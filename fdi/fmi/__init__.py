"""The FMI side of ``fdi``, built on the math and knowing nothing of the studies or the command line.

* :mod:`fdi.fmi.slave`, :mod:`fdi.fmi.plantslave`: helpers the pythonfmu slaves of ``fmu_src/`` are written with;
* :mod:`fdi.fmi.build`: builds those FMUs (and the native one) reproducibly into a folder;
* :mod:`fdi.fmi.codegen`: the diagnoser as C99 code; :mod:`fdi.fmi.native`: the native FMU around it;
  :mod:`fdi.fmi.replay`: steps a diagnoser FMU on recorded data;
* :mod:`fdi.fmi.contract`: the plant contract checked on an FMU;
* :mod:`fdi.fmi.ssp`: SSP 1.0 system descriptions (read, check, write, pack) and the robot's system;
* :mod:`fdi.fmi.master`: a generic fixed-step co-simulation master (SSP in, FMI 2.0 and 3.0 FMUs stepped, record
  out), with its parts :mod:`fdi.fmi.master_result`, :mod:`fdi.fmi.master_units`, :mod:`fdi.fmi.master_instances`,
  :mod:`fdi.fmi.master_hosts`, :mod:`fdi.fmi.master_loop` and the compiled loop :mod:`fdi.fmi.steploop`;
* :mod:`fdi.fmi.log`: FMU log capture.

Nothing is imported here: ``import fdi.fmi`` costs nothing until a module is used.
"""
