rim_add_test(NAME train_test SRCS retriever_test.cc retriever_fixtures.cc LINK rim_train opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME distributed_test SRCS distributed_test.cc retriever_fixtures.cc LINK rim_train opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME distill_test SRCS distill_test.cc LINK rim_train opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME teacher_test SRCS teacher_test.cc LINK rim_teacher opencv_core opencv_imgcodecs)
