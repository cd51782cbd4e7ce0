rim_add_test(NAME rim_render_test NO_TORCH SRCS renderer_test.cc sampler_test.cc LINK rim_render)
