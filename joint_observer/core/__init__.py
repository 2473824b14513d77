"""The ROS-free core (numpy, scipy, numba), in folders by job, each a layer.

Bottom up; a module imports its own folder and lower layers only, by every kind of import
(module level, under TYPE_CHECKING, inside a function), and there is no cycle
(test/test_core_imports.py holds it; ``python test/test_core_imports.py`` prints the graph):

0. the ground, the modules right here: errors, units, compiled (numba's njit), exact and
   fixed_math (the same bits on every CPU), state (layouts), schema (parameters);
1. ``linear``: the LTI system and its discretization, gain design;
2. ``models``: a joint model per file;
3. ``estimators``: an estimator per file, the outlier gate, the Kalman kernel;
4. ``identification``, ``smoothing``, ``plant``: what a record says, the smoother, the
   simulated joint and the control law;
5. ``config``: schemas, parsing, params files, the registry, the factories;
6. ``stream``, ``closed_loop``: messages to estimates; the loop's theory and the lab.

Rule for the ground: it imports nothing of joint_observer but the ground. The algorithms
(layers 1 to 4) take plain values, or a small protocol they declare themselves
(``EstimatorConfig``, ``ModelConfig``), never a config class: the config builds them.
"""
