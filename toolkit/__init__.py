"""vocalgrid.toolkit: the algorithms (geometry, calibration, detection, labelling, triangulation,
reconstruction, evaluation). Arrays in, arrays out; imports without Mitsuba or h5py."""
