rim_add_test(NAME losses_test SRCS metric_losses_test.cc LINK rim_losses)
rim_add_test(NAME local_distill_test SRCS local_distill_test.cc LINK rim_losses)
rim_add_test(NAME correspondence_loss_test SRCS correspondence_test.cc LINK rim_losses)
