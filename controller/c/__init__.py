"""The controller as portable C99 for a microcontroller (docs/c-controller.md): the estimator, kw2
and the RBF policies, the E2E protection and the parameter block of docs/bus.md, built with gcc
at first use against the codec ``cantools generate_c_source`` makes from dbc/vawt.dbc."""
