rim_add_test(NAME losses_test SRCS metric_losses_test.cc LINK rim_losses)
