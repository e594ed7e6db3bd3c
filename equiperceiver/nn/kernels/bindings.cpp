// The Python module that torch.utils.cpp_extension builds around the kernels. Importing it runs the
// TORCH_LIBRARY_IMPL blocks of every source, which register the CPU implementations of the equiperceiver::
// ops (schemas, fake implementations and autograd: equiperceiver/nn/kernels/ops.py); it exports nothing else,
// so it needs no pybind11 (Python's C API alone: a fast build).
#include <Python.h>

#define EQUIPERCEIVER_CONCAT(a, b) a##b
#define EQUIPERCEIVER_INIT(name) EQUIPERCEIVER_CONCAT(PyInit_, name)
#define EQUIPERCEIVER_STRING(name) #name
#define EQUIPERCEIVER_NAME(name) EQUIPERCEIVER_STRING(name)

static PyModuleDef module = {PyModuleDef_HEAD_INIT, EQUIPERCEIVER_NAME(TORCH_EXTENSION_NAME),
                             "equiperceiver's fused CPU kernels (torch.ops.equiperceiver)", -1, nullptr};

PyMODINIT_FUNC EQUIPERCEIVER_INIT(TORCH_EXTENSION_NAME)(void) { return PyModule_Create(&module); }
